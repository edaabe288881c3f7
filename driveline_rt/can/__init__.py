"""The CAN edge: DBC codec, signal mapping, J1939 helpers and CAN log formats."""
