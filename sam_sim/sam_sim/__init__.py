"""SAM lightweight simulator: suspended double pendulum, arm dynamics and emulated EPOS4 drives on a CAN bus."""
