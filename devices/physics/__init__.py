"""Pure physics models: kinematics, actuation maps and plant models (mm, rad)."""
