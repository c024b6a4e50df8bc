"""Pure physics models: actuation maps and plant models (mm, rad); CC maths is `hil.kinematics`."""
