"""The 6-DOF arm: kinematics, the capture point and the capture motion planning."""
