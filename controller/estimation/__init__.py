"""Estimating the patient (seed 002 §4.1-4.2, seed 002 §4): torque without a torque sensor, then
the patient's joint stiffness and damping from it.

* :class:`MomentumObserver`: De Luca's generalised-momentum observer (4.8).
* :class:`SeedKalmanEstimator`: the seed's Kalman filter on the momentum (4.12-4.29).
* :class:`AugmentedKalmanEstimator`: our Kalman filter on ``[p, tau_user]``.
* :func:`estimate_impedance` (a simulated session) and :func:`estimate_step_impedance` (one
  finished step, for controllers that learn between steps): least squares per joint, sub-phase
  and step (4.30, 4.31); :class:`ImpedanceTracker`, the recursive form with forgetting for a
  live estimate.

Every estimator uses measured signals only: encoder angles with their noise, the torque the
exoskeleton applied at the joints, the reference and the gait sub-phase.


Import from the submodules: ``base`` (the protocol), ``observer``, ``kalman``,
``impedance_ls`` (least squares), ``registry`` (:func:`make_estimator` by name), ``report``.
"""
