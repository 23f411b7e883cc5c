"""What only makes sense on a simulation: the simulator, scenario files, metrics (seed 002
eqs. 5.1-5.3), summaries, export, the estimators evaluated against the impedance the simulator
drew, the assessment walk behind ``exotutor suggest``, a simulated session through the
real-time loop, and the seed's and cohort studies. The simulated system itself (setup, leg,
patient, actuator, result) is :mod:`controller.system`, below the loop and the estimators.
"""
