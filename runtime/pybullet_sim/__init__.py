"""PyBullet simulator."""
