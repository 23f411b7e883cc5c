"""The simulated patient and session: simulator, patient presets, actuator, sensor filters,
scenario files, metrics (seed 002 eqs. 5.1-5.3), summaries, export and the seed's studies.
"""
