"""Where the patient is in the gait cycle: adaptive oscillators and their analysis, the live gait-
phase estimator, its calibration, gait events, the AFO baseline and recorded trials.
"""
