"""The vectorised MuJoCo tracking environment for GMT training."""
