"""Vision on simulated sensor data: depth camera, screw pose, skeleton tracking, virtual buttons."""
