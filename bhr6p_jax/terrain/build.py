"""The compiled structure of a terrain kind: the robot MJCF plus that kind's geoms.

The structure depends only on the spec's static parts (kind, counts, heightfield resolution,
platform size) and on the range limits that bound it (the heightfield's elevation scale, the
depth of the catch floor), never on a draw: every world of a batch shares one compiled program,
and :func:`bhr6p_jax.terrain.sample_worlds` varies geom poses (and sizes) or heightfield data.

Terrain geoms only receive contacts (contype 0), like the floor, so they pair with the 8 sole
spheres (conaffinity 1) and, course boxes alone (conaffinity 3), with the 4 sole edges.  Where a kind has more than a few terrain geoms, the MJX numeric
``max_contact_points`` keeps the solver to the closest contacts (:data:`CONTACTS_PER_SOLE`
per sole sphere); C MuJoCo ignores it.
"""
from __future__ import annotations

import math

import mujoco
import numpy as np

from bhr6p_jax.robot import constants as rc
from bhr6p_jax.terrain import course, rough
from bhr6p_jax.terrain.spec import TerrainSpec, hfield_shape

TERRAIN_BODY = "terrain"
PIECE_GEOM = "terrain_piece_{}"
HFIELD = "terrain_hfield"
PLATFORM_BODY = "terrain_platform"
PLATFORM_THICKNESS_M = 0.1

CONTACTS_PER_SOLE = {"course": 3, "rough": 4, "platform": 1}
"""Contacts one sole sphere may need at once: at a course edge it touches two boxes (one
spare), a heightfield emits up to 4 per sphere, on the platform it touches the plate (or, once
fallen off, the catch floor).  MJX keeps the deepest contacts; it reports a separated sphere and
box at distance 1, so touching pairs always win."""

EDGE_CONTACTS_ON_COURSE = 4
"""Contacts one sole edge (a capsule) may need at once on a course: across a box's edge it
touches two boxes, two contacts each."""
COURSE_CONAFFINITY = 3
"""Course boxes pair with the sole spheres (contype 1) and the sole edges (contype 2)."""

COURSE_KINDS = ("stairs", "slope", "mixed")


def piece_geom_names(spec: TerrainSpec) -> list[str]:
    if spec.kind not in COURSE_KINDS:
        return []
    return [PIECE_GEOM.format(i) for i in range(course.n_pieces(spec.kind, spec.params))]


def floor_height(spec: TerrainSpec) -> float:
    """Height of the floor plane: 0 for flat, else a catch floor below everything (m)."""
    p = spec.params
    if spec.kind == "flat":
        return 0.0
    if spec.kind in COURSE_KINDS:
        low = course.level_bounds(spec.kind, p)[0]
    elif spec.kind == "rough":
        low = -p.amplitude_m.hi
    else:  # platform: its low edge at the largest tilt
        low = -p.half_size_m * math.sin(math.radians(p.max_angle_deg.hi)) - PLATFORM_THICKNESS_M
    return low - course.CATCH_DEPTH_M


def build_spec(spec: TerrainSpec) -> mujoco.MjSpec:
    """The robot's ``MjSpec`` with this kind's terrain added (not compiled).

    Terrain geoms belong to a static body ``terrain`` (the platform is its own mocap body), both
    added after the robot, so robot body and geom ids are those of ``robot.constants``.  A caller
    may add bodies of its own (e.g. a test probe) before compiling; compile with
    :func:`compile_spec`.
    """
    s = mujoco.MjSpec.from_file(str(rc.model_path()))
    p = spec.params
    s.geom("floor").pos = [0.0, 0.0, floor_height(spec)]
    contact = dict(contype=0, conaffinity=1, group=0)
    if spec.kind in COURSE_KINDS:
        body = s.worldbody.add_body(name=TERRAIN_BODY)
        for i, name in enumerate(piece_geom_names(spec)):
            body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=[0.5, course.HALF_WIDTH_M, 0.5 * course.THICKNESS_M],
                          pos=[0.0, 0.0, -course.BURY_M], rgba=_piece_rgba(i),
                          **dict(contact, conaffinity=COURSE_CONAFFINITY))
        _limit_contacts(s, len(piece_geom_names(spec)), CONTACTS_PER_SOLE["course"], EDGE_CONTACTS_ON_COURSE)
    elif spec.kind == "rough":
        rows, cols = hfield_shape(p)
        s.add_hfield(name=HFIELD, size=rough.hfield_size(p), nrow=rows, ncol=cols,
                     userdata=[0.5] * (rows * cols))
        body = s.worldbody.add_body(name=TERRAIN_BODY)
        body.add_geom(name=HFIELD, type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=HFIELD,
                      pos=rough.hfield_geom_pos(p), rgba=[0.45, 0.42, 0.38, 1.0], **contact)
        _limit_contacts(s, CONTACTS_PER_SOLE["rough"], CONTACTS_PER_SOLE["rough"])
    elif spec.kind == "platform":  # a mocap body must be a child of the world body
        body = s.worldbody.add_body(name=PLATFORM_BODY, mocap=True, pos=[0.0, 0.0, 0.0])
        body.add_geom(name=PLATFORM_BODY, type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[p.half_size_m, p.half_size_m, 0.5 * PLATFORM_THICKNESS_M],
                      pos=[0.0, 0.0, -0.5 * PLATFORM_THICKNESS_M], rgba=[0.55, 0.5, 0.4, 1.0],
                      **contact)
        _limit_contacts(s, 1, CONTACTS_PER_SOLE["platform"])
    return s


def _limit_contacts(s: mujoco.MjSpec, terrain_per_sole: int, keep_per_sole: int, keep_per_edge: int = 0) -> None:
    """Set MJX's ``max_contact_points`` if it keeps fewer contacts than the model has: each sole
    sphere has ``terrain_per_sole`` terrain contacts plus one with the floor; on a course each
    sole edge adds ``keep_per_edge``."""
    if keep_per_sole < terrain_per_sole + 1:
        n_soles = int(np.asarray(rc.SOLE_GEOM_IDS).size)
        n_edges = int(np.asarray(rc.SOLE_EDGE_GEOM_IDS).size)
        s.add_numeric(name="max_contact_points", data=[float(n_soles * keep_per_sole + n_edges * keep_per_edge)])


def allow_moving_geoms(m: mujoco.MjModel, spec: TerrainSpec) -> None:
    """Let C MuJoCo follow course geoms re-posed after compiling (MJX needs nothing of this).

    The compiler marks a geom posed like its body (here: identity quat) so that C MuJoCo skips
    its rotation, and it precomputes each body's bounding-volume tree from the compiled geom
    poses for the collision mid-phase; both go stale once a world's poses are written.
    """
    for name in piece_geom_names(spec):
        m.geom_sameframe[m.geom(name).id] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
    if piece_geom_names(spec):
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE


def _piece_rgba(i: int) -> list[float]:
    shade = 0.50 + 0.08 * (i % 2)
    return [shade, shade, shade + 0.04, 1.0]


def compile_spec(s: mujoco.MjSpec, spec: TerrainSpec) -> mujoco.MjModel:
    """Compile an ``MjSpec`` from :func:`build_spec` (possibly with bodies added)."""
    m = s.compile()
    allow_moving_geoms(m, spec)
    if spec.kind == "rough":
        m.hfield_data[:] = 0.5  # height 0; set here since the compiler may rescale user data
    return m


def build_model(spec: TerrainSpec) -> mujoco.MjModel:
    """The robot on this kind's terrain structure, compiled (a fresh model on every call).

    Before :func:`~bhr6p_jax.terrain.sample_worlds` places them, course boxes are buried below
    the floor, the heightfield is flat at height 0 and the platform is level; the floor is lowered
    (see :func:`floor_height`) for every kind but ``flat``.
    """
    return compile_spec(build_spec(spec), spec)
