"""Everything that needs a pybullet client: the world (robots, ground, physics) and the LIDAR."""
