"""driveline-rt: hybrid Kalman observer of driveline shaft torque and road slope on J1939 CAN."""

__version__ = "0.1.0"
