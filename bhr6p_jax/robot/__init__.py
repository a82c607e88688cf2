"""BHR-6P-like biped: MJCF model, named constants and leg kinematics."""
from bhr6p_jax.robot import constants
from bhr6p_jax.robot.constants import load_model, model_path
from bhr6p_jax.robot.kinematics import (
    center_of_pressure,
    foot_generalized_force,
    ground_wrench,
    leg_fk,
    leg_ik,
    quat_to_rot,
    rot_to_rpy,
    rot_x,
    rot_y,
    rot_z,
    rpy_to_rot,
    sole_corners_fk,
)

__all__ = [
    "center_of_pressure",
    "constants",
    "foot_generalized_force",
    "ground_wrench",
    "leg_fk",
    "leg_ik",
    "load_model",
    "model_path",
    "quat_to_rot",
    "rot_to_rpy",
    "rot_x",
    "rot_y",
    "rot_z",
    "rpy_to_rot",
    "sole_corners_fk",
]
