"""LeRobot dataset export."""
