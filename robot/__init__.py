"""The common robot interface (robot.interface), the SCARA model (robot.model) and its kinematics."""
