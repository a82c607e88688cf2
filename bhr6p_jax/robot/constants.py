"""Robot constants, each read once from the MJCF (``bhr6p.xml``) by name.

Nothing here is typed in twice: indices, masses, lengths and sole geometry come from the compiled
``mujoco.MjModel``, so a change to the XML propagates everywhere.  Arrays are read-only NumPy
arrays; leg-indexed arrays have a leading axis of 2 (0 = left, 1 = right).

Sole geometry follows the paper's notation (foot frame at the ankle point, x forward, y left):
front ``a``, lateral extent toward -y ``b``, back ``c``, lateral extent toward +y ``d``; the corners
are ordered (a, d), (a, -b), (-c, -b), (-c, d).
"""
from __future__ import annotations

import importlib.resources
import pathlib

import mujoco
import numpy as np

MODEL_FILE = "bhr6p.xml"

LEG_NAMES = ("left", "right")
LEG_JOINT_NAMES = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
NUM_LEGS = len(LEG_NAMES)
NUM_LEG_JOINTS = len(LEG_JOINT_NAMES)
NUM_SOLE_CORNERS = 4
NUM_SOLE_EDGES = 2
LEFT, RIGHT = 0, 1
HIP_YAW, HIP_ROLL, HIP_PITCH, KNEE, ANKLE_PITCH, ANKLE_ROLL = range(NUM_LEG_JOINTS)

JOINT_NAMES = tuple(tuple(f"{leg}_{j}" for j in LEG_JOINT_NAMES) for leg in LEG_NAMES)
"""(2, 6) joint names; actuators carry the same names."""

STAND_KEYFRAME = "stand"


def model_path() -> pathlib.Path:
    """Path of the robot MJCF, shipped as package data of ``bhr6p_jax.robot``."""
    resource = importlib.resources.files(__package__).joinpath(MODEL_FILE)
    return pathlib.Path(str(resource))


def load_model() -> mujoco.MjModel:
    """A fresh compiled ``mujoco.MjModel`` of the robot on the flat floor."""
    return mujoco.MjModel.from_xml_path(str(model_path()))


def _ro(x, dtype=None) -> np.ndarray:
    a = np.array(x, dtype=dtype)
    a.setflags(write=False)
    return a


def _ids(model, obj: mujoco.mjtObj, names) -> np.ndarray:
    return _ro([[mujoco.mj_name2id(model, obj, n) for n in row] for row in names], np.int32)


def _read_constants(model: mujoco.MjModel) -> dict:
    jnt, body, site = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE
    c: dict = {}

    joint_ids = _ids(model, jnt, JOINT_NAMES)
    c["LEG_JOINT_IDS"] = joint_ids
    c["LEG_QPOS_ADR"] = _ro(model.jnt_qposadr[joint_ids], np.int32)
    c["LEG_QVEL_ADR"] = _ro(model.jnt_dofadr[joint_ids], np.int32)
    c["LEG_ACTUATOR_IDS"] = _ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, JOINT_NAMES)
    c["LEG_JOINT_RANGE_RAD"] = _ro(model.jnt_range[joint_ids])
    c["LEG_BODY_IDS"] = _ro(model.jnt_bodyid[joint_ids], np.int32)

    root = model.joint("root")
    c["ROOT_QPOS_ADR"] = int(root.qposadr[0])
    c["ROOT_QVEL_ADR"] = int(root.dofadr[0])

    sensor_names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, i)
                    for i in range(model.nsensor)]
    c["SENSOR_ADR"] = {n: int(model.sensor_adr[i]) for i, n in enumerate(sensor_names)}
    c["SENSOR_DIM"] = {n: int(model.sensor_dim[i]) for i, n in enumerate(sensor_names)}

    def sensor_idx(name):
        adr, dim = c["SENSOR_ADR"][name], c["SENSOR_DIM"][name]
        return list(range(adr, adr + dim))

    c["FORCE_SENSOR_IDX"] = _ro([sensor_idx(f"{leg}_force") for leg in LEG_NAMES], np.int32)
    c["TORQUE_SENSOR_IDX"] = _ro([sensor_idx(f"{leg}_torque") for leg in LEG_NAMES], np.int32)
    c["BODY_QUAT_IDX"] = _ro(sensor_idx("body_quat"), np.int32)
    c["BODY_GYRO_IDX"] = _ro(sensor_idx("body_gyro"), np.int32)
    c["BODY_ACCEL_IDX"] = _ro(sensor_idx("body_accel"), np.int32)

    c["PELVIS_BODY_ID"] = int(model.body("pelvis").id)
    c["FOOT_BODY_IDS"] = _ids(model, body, [[f"{leg}_foot" for leg in LEG_NAMES]])[0]
    c["IMU_SITE_ID"] = int(model.site("imu").id)
    c["HEAD_TOP_SITE_ID"] = int(model.site("head_top").id)
    c["FT_SITE_IDS"] = _ids(model, site, [[f"{leg}_ft" for leg in LEG_NAMES]])[0]
    c["SOLE_CORNER_SITE_IDS"] = _ids(
        model, site, [[f"{leg}_corner_{k}" for k in range(NUM_SOLE_CORNERS)] for leg in LEG_NAMES])
    c["SOLE_GEOM_IDS"] = _ids(
        model, mujoco.mjtObj.mjOBJ_GEOM,
        [[f"{leg}_sole_{k}" for k in range(NUM_SOLE_CORNERS)] for leg in LEG_NAMES])
    c["SOLE_EDGE_GEOM_IDS"] = _ids(
        model, mujoco.mjtObj.mjOBJ_GEOM, [[f"{leg}_edge_{k}" for k in range(NUM_SOLE_EDGES)] for leg in LEG_NAMES])
    c["FLOOR_GEOM_ID"] = int(model.geom("floor").id)
    c["SOLE_SPHERE_RADIUS_M"] = float(model.geom_size[c["SOLE_GEOM_IDS"][0, 0], 0])

    c["TOTAL_MASS_KG"] = float(model.body_subtreemass[c["PELVIS_BODY_ID"]])
    c["GRAVITY_MPS2"] = float(-model.opt.gravity[2])
    c["ROBOT_WEIGHT_N"] = c["TOTAL_MASS_KG"] * c["GRAVITY_MPS2"]
    c["FOOT_MASS_KG"] = _ro(model.body_mass[c["FOOT_BODY_IDS"]])
    # The ft site is at the foot-body origin with identity orientation (asserted below), so the
    # body's CoM offset is already in the sensor frame about the ankle point.
    c["FOOT_COM_FOOT"] = _ro(model.body_ipos[c["FOOT_BODY_IDS"]])

    corners = model.site_pos[c["SOLE_CORNER_SITE_IDS"]]  # (2, 4, 3), foot frame
    c["SOLE_CORNERS_FOOT"] = _ro(corners)
    c["SOLE_A_M"] = _ro(corners[:, 0, 0])
    c["SOLE_B_M"] = _ro(-corners[:, 1, 1])
    c["SOLE_C_M"] = _ro(-corners[:, 2, 0])
    c["SOLE_D_M"] = _ro(corners[:, 0, 1])
    c["ANKLE_TO_SOLE_M"] = float(-corners[0, 0, 2])

    hip_body = c["LEG_BODY_IDS"][:, HIP_YAW]
    c["HIP_OFFSET_PELVIS"] = _ro(model.body_pos[hip_body])
    c["THIGH_LENGTH_M"] = float(-model.body_pos[c["LEG_BODY_IDS"][0, KNEE], 2])
    c["SHANK_LENGTH_M"] = float(-model.body_pos[c["LEG_BODY_IDS"][0, ANKLE_PITCH], 2])
    c["LEG_LENGTH_M"] = c["THIGH_LENGTH_M"] + c["SHANK_LENGTH_M"]
    c["STRAIGHT_PELVIS_HEIGHT_M"] = float(
        -c["HIP_OFFSET_PELVIS"][0, 2] + c["LEG_LENGTH_M"] + c["ANKLE_TO_SOLE_M"])

    key = model.key(STAND_KEYFRAME)
    c["STAND_KEY_ID"] = int(key.id)
    c["STAND_QPOS"] = _ro(key.qpos)
    c["STAND_LEG_Q"] = _ro(key.qpos[c["LEG_QPOS_ADR"]])
    c["STAND_PELVIS_HEIGHT_M"] = float(key.qpos[c["ROOT_QPOS_ADR"] + 2])

    _check_structure(model, c)
    return c


def _check_structure(model: mujoco.MjModel, c: dict) -> None:
    """The analytic kinematics relies on these facts of the MJCF; fail loudly if it drifts."""
    axes = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [1, 0, 0]], float)
    assert np.allclose(model.jnt_axis[c["LEG_JOINT_IDS"]], axes[None]), "leg joint axes"
    assert np.allclose(model.jnt_pos[c["LEG_JOINT_IDS"]], 0.0), "joints at body origins"
    for leg in range(NUM_LEGS):
        bodies = c["LEG_BODY_IDS"][leg]
        for k in (HIP_ROLL, HIP_PITCH, ANKLE_ROLL):
            assert np.allclose(model.body_pos[bodies[k]], 0.0), "intersecting axes"
        assert np.allclose(model.body_quat[bodies], [1, 0, 0, 0]), "unrotated leg bodies"
        assert np.allclose(model.body_pos[bodies[KNEE]], [0, 0, -c["THIGH_LENGTH_M"]])
        assert np.allclose(model.body_pos[bodies[ANKLE_PITCH]], [0, 0, -c["SHANK_LENGTH_M"]])
        assert bodies[ANKLE_ROLL] == c["FOOT_BODY_IDS"][leg], "foot body is below ankle roll"
        ft = c["FT_SITE_IDS"][leg]
        assert model.site_bodyid[ft] == c["FOOT_BODY_IDS"][leg]
        assert np.allclose(model.site_pos[ft], 0.0), "ft site at the ankle point"
        assert np.allclose(model.site_quat[ft], [1, 0, 0, 0]), "ft site in the foot frame"


_C = _read_constants(load_model())

LEG_JOINT_IDS: np.ndarray = _C["LEG_JOINT_IDS"]
"""(2, 6) MuJoCo joint ids."""
LEG_QPOS_ADR: np.ndarray = _C["LEG_QPOS_ADR"]
"""(2, 6) addresses into qpos: ``qpos[LEG_QPOS_ADR]`` is the (2, 6) leg joint angles (rad)."""
LEG_QVEL_ADR: np.ndarray = _C["LEG_QVEL_ADR"]
"""(2, 6) addresses into qvel / qfrc_* (rad/s, N m)."""
LEG_ACTUATOR_IDS: np.ndarray = _C["LEG_ACTUATOR_IDS"]
"""(2, 6) actuator ids: ``ctrl.at[LEG_ACTUATOR_IDS].set(q_ref)`` with q_ref (2, 6) in rad."""
LEG_JOINT_RANGE_RAD: np.ndarray = _C["LEG_JOINT_RANGE_RAD"]
"""(2, 6, 2) joint [lower, upper] limits (rad), also the servo ctrlrange."""
LEG_BODY_IDS: np.ndarray = _C["LEG_BODY_IDS"]
"""(2, 6) body moved by each leg joint; column ANKLE_ROLL is the foot."""
ROOT_QPOS_ADR: int = _C["ROOT_QPOS_ADR"]
"""qpos[ROOT_QPOS_ADR : +3] pelvis position (m), [+3 : +7] pelvis quaternion (w, x, y, z)."""
ROOT_QVEL_ADR: int = _C["ROOT_QVEL_ADR"]
"""qvel[ROOT_QVEL_ADR : +3] pelvis linear velocity (world), [+3 : +6] angular velocity (local)."""

SENSOR_ADR: dict = _C["SENSOR_ADR"]
"""Sensor name -> address in sensordata."""
SENSOR_DIM: dict = _C["SENSOR_DIM"]
"""Sensor name -> dimension."""
FORCE_SENSOR_IDX: np.ndarray = _C["FORCE_SENSOR_IDX"]
"""(2, 3) sensordata indices of the raw ankle force sensors (N, foot frame)."""
TORQUE_SENSOR_IDX: np.ndarray = _C["TORQUE_SENSOR_IDX"]
"""(2, 3) sensordata indices of the raw ankle torque sensors (N m, foot frame, ankle point)."""
BODY_QUAT_IDX: np.ndarray = _C["BODY_QUAT_IDX"]
"""(4,) sensordata indices of the IMU orientation quaternion (w, x, y, z), world frame."""
BODY_GYRO_IDX: np.ndarray = _C["BODY_GYRO_IDX"]
"""(3,) sensordata indices of the IMU angular velocity (rad/s, IMU frame)."""
BODY_ACCEL_IDX: np.ndarray = _C["BODY_ACCEL_IDX"]
"""(3,) sensordata indices of the IMU specific force (m/s^2, IMU frame; +g up at rest)."""

PELVIS_BODY_ID: int = _C["PELVIS_BODY_ID"]
FOOT_BODY_IDS: np.ndarray = _C["FOOT_BODY_IDS"]
"""(2,) foot bodies (below the ankle-roll joint)."""
IMU_SITE_ID: int = _C["IMU_SITE_ID"]
HEAD_TOP_SITE_ID: int = _C["HEAD_TOP_SITE_ID"]
FT_SITE_IDS: np.ndarray = _C["FT_SITE_IDS"]
"""(2,) force/torque sites, at the ankle point with the foot's orientation."""
SOLE_CORNER_SITE_IDS: np.ndarray = _C["SOLE_CORNER_SITE_IDS"]
"""(2, 4) sole-corner sites on the sole plane, paper order (a, d), (a, -b), (-c, -b), (-c, d)."""
SOLE_GEOM_IDS: np.ndarray = _C["SOLE_GEOM_IDS"]
"""(2, 4) the corner spheres of the soles, same order as the corner sites: with the edges below,
the only robot geoms that collide."""
SOLE_EDGE_GEOM_IDS: np.ndarray = _C["SOLE_EDGE_GEOM_IDS"]
"""(2, 2) capsules along each sole's long edges (+y side, -y side) that touch course boxes only."""
FLOOR_GEOM_ID: int = _C["FLOOR_GEOM_ID"]
SOLE_SPHERE_RADIUS_M: float = _C["SOLE_SPHERE_RADIUS_M"]

TOTAL_MASS_KG: float = _C["TOTAL_MASS_KG"]
GRAVITY_MPS2: float = _C["GRAVITY_MPS2"]
"""Magnitude of gravity (m/s^2); gravity points along world -z."""
ROBOT_WEIGHT_N: float = _C["ROBOT_WEIGHT_N"]
FOOT_MASS_KG: np.ndarray = _C["FOOT_MASS_KG"]
"""(2,) mass below each force/torque sensor (kg)."""
FOOT_COM_FOOT: np.ndarray = _C["FOOT_COM_FOOT"]
"""(2, 3) CoM of each foot body relative to the ankle point, foot frame (m)."""

SOLE_CORNERS_FOOT: np.ndarray = _C["SOLE_CORNERS_FOOT"]
"""(2, 4, 3) sole corners in the foot frame (m), on the sole plane z = -ANKLE_TO_SOLE_M."""
SOLE_A_M: np.ndarray = _C["SOLE_A_M"]
"""(2,) sole front extent a (m)."""
SOLE_B_M: np.ndarray = _C["SOLE_B_M"]
"""(2,) sole extent toward -y, b (m)."""
SOLE_C_M: np.ndarray = _C["SOLE_C_M"]
"""(2,) sole back extent c (m)."""
SOLE_D_M: np.ndarray = _C["SOLE_D_M"]
"""(2,) sole extent toward +y, d (m)."""
ANKLE_TO_SOLE_M: float = _C["ANKLE_TO_SOLE_M"]
"""Ankle point to sole plane along the foot's -z (m)."""

HIP_OFFSET_PELVIS: np.ndarray = _C["HIP_OFFSET_PELVIS"]
"""(2, 3) hip centre in the pelvis frame (m)."""
THIGH_LENGTH_M: float = _C["THIGH_LENGTH_M"]
SHANK_LENGTH_M: float = _C["SHANK_LENGTH_M"]
LEG_LENGTH_M: float = _C["LEG_LENGTH_M"]
"""Hip centre to ankle point with a straight knee (m)."""
STRAIGHT_PELVIS_HEIGHT_M: float = _C["STRAIGHT_PELVIS_HEIGHT_M"]
"""Pelvis-frame height above the sole plane with straight legs (m)."""

STAND_KEY_ID: int = _C["STAND_KEY_ID"]
STAND_QPOS: np.ndarray = _C["STAND_QPOS"]
"""(nq,) qpos of the ``stand`` keyframe (knees slightly bent, feet flat on the floor)."""
STAND_LEG_Q: np.ndarray = _C["STAND_LEG_Q"]
"""(2, 6) leg joint angles of the ``stand`` keyframe (rad)."""
STAND_PELVIS_HEIGHT_M: float = _C["STAND_PELVIS_HEIGHT_M"]

del _C
