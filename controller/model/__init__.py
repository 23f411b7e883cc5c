"""The leg and its reference: dynamics (seed 002 App. A), anthropometry, exoskeleton joints, the
gait reference from human data, the impedance law, integrators and angle conventions.
"""
