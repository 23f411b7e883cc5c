"""Controllers: the protocol and registry, transparent and fixed impedance, the stiffness MPC
(seed 002 ch. 6), the per-step optimum (seed 002 sec. 4.3) and hip assistance by oscillator.
"""
