"""The live service: MAVLink in, estimator and planner, guidance out."""
