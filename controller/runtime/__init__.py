"""What runs a session in real time: the plant interface, the simulated plant, timing, the command
protocol, the loop, its process, the shared-memory channel, safety and telemetry.
"""
