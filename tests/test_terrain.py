"""Terrain: specs, compiled structure, per-world draws, against C MuJoCo ray casts and contacts."""
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from bhr6p_jax import terrain
from bhr6p_jax.robot import constants as rc

HEIGHT_TOL_M = 1e-5  # float32 geom poses against C MuJoCo ray casts
ANGLE_TOL_DEG = 1e-4
PLANNED_OVERHANG_TOL_M = 0.01  # a toe or heel this far over an edge still stands on its own level
REST_TOL_M = 1.5e-3  # contact penetration of a resting sphere (default solref/solimp)
CONFIG_NAMES = ("flat", "stairs", "stairs_random", "fig10", "step_up", "slope", "rough", "mixed", "platform")
SMALL_ROUGH = {"kind": "rough", "amplitude_m": [0.01, 0.03], "wavelength_m": [0.3, 0.6],
               "start_x_m": [0.8, 1.2], "length_m": 4.0, "width_m": 1.0, "resolution_m": 0.05}
TERRAIN_GROUP = np.array([1, 0, 0, 0, 0, 0], np.uint8)  # terrain and floor: geom group 0
RAY_TOP_M = 5.0


def _sample(spec, n, seed=0):
    m = terrain.build_model(spec)
    mb, in_axes, info = terrain.sample_worlds(spec, m, mjx.put_model(m), jax.random.PRNGKey(seed), n)
    return m, mb, in_axes, info


def _world(info, i):
    return {k: v[i] for k, v in info.items()}


def _ray_height(m, d, x, y):
    """Height of the topmost terrain surface at (x, y), by a C MuJoCo ray cast from above."""
    gid = np.zeros(1, np.int32)
    dist = mujoco.mj_ray(m, d, np.array([x, y, RAY_TOP_M]), np.array([0.0, 0.0, -1.0]),
                         TERRAIN_GROUP, 1, -1, gid)
    return RAY_TOP_M - dist


def _forward(m):
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return d


# --------------------------------------------------------------------------- specs


@pytest.mark.parametrize("name", CONFIG_NAMES)
def test_named_configs_load(name):
    spec = terrain.load_spec(name)
    hash(spec)
    assert spec == terrain.load_spec(terrain.CONFIG_DIR / f"{name}.yaml")


def test_paper_values_in_configs():
    from bhr6p_jax.experiments import reproduce

    assert terrain.load_spec("fig10") == terrain.parse_spec(reproduce.FIG10_TERRAIN)
    fig10, step_up = terrain.load_spec("fig10").params, terrain.load_spec("step_up").params
    assert (step_up.profile, step_up.height_m) == ("up", terrain.Range(0.04, 0.04))
    assert step_up.start_x_m == fig10.start_x_m and step_up.steps == fig10.steps == 1
    assert terrain.load_spec("stairs").params.height_m == terrain.Range(0.04, 0.04)
    assert terrain.load_spec("stairs_random").params.height_m == terrain.Range(0.02, 0.05)
    slope = terrain.load_spec("slope").params
    assert (slope.alpha_deg.lo, slope.beta_deg.lo) == (5.0, 2.0)
    mixed = terrain.load_spec("mixed").params
    assert (mixed.h_max_m, mixed.alpha_max_deg, mixed.beta_max_deg) == (0.04, 5.0, 2.0)
    assert terrain.load_spec("platform").params.rate_deg_s.lo == 5.73


def _sole_overhang_m(foot_x_m, edge_x_m):
    """How far the smaller part of each planned sole lies beyond an edge it spans (0 if none)."""
    front, back = float(rc.SOLE_A_M.max()), float(rc.SOLE_C_M.max())
    past, short = edge_x_m - (foot_x_m - back), (foot_x_m + front) - edge_x_m
    return np.where((past > 0) & (short > 0), np.minimum(past, short), 0.0)


def test_fig10_edges_lie_between_planned_footfalls():
    """At 4.09 km/h no planned sole spans an edge of the fig10 course (beyond the tolerance), for
    every start in its range; the planner's footfalls against the course's geometry."""
    import dataclasses

    from bhr6p_jax import config as config_lib
    from bhr6p_jax.planning import footsteps

    gait = dataclasses.replace(config_lib.build({}).gait, speed_kmh=4.09)
    foot_x = np.asarray(footsteps.footprint_x_m(gait, 12, gait.speed_m_s))
    p = terrain.load_spec("fig10").params
    assert (p.profile, p.steps) == ("up_down", 1)
    for x0 in np.linspace(p.start_x_m.lo, p.start_x_m.hi, 17):
        for edge in (x0, x0 + p.length_m.lo, x0 + p.length_m.hi):
            assert _sole_overhang_m(foot_x, edge).max() <= PLANNED_OVERHANG_TOL_M, (x0, edge)
    # the 1.5 m top of the earlier course put a heel on its down edge for most starts
    assert _sole_overhang_m(foot_x, p.start_x_m.hi + 1.5).max() > 0.1


@pytest.mark.parametrize(
    "data, key",
    [
        ({}, "kind"),
        ({"kind": "stair"}, "kind"),
        ({"kind": "stairs", "heigth_m": 0.04}, "heigth_m"),
        ({"kind": "stairs", "height_m": [0.05, 0.02]}, "height_m"),
        ({"kind": "stairs", "height_m": "high"}, "height_m"),
        ({"kind": "stairs", "height_m": [0.01, 0.02, 0.03]}, "height_m"),
        ({"kind": "stairs", "height_m": 0.5}, "height_m"),
        ({"kind": "stairs", "steps": 1.5}, "steps"),
        ({"kind": "stairs", "profile": "up", "length_m": 2.0}, "length_m"),
        ({"kind": "stairs", "profile": "down"}, "profile"),
        ({"kind": "rough", "resolution_m": [0.02, 0.05]}, "resolution_m"),
        ({"kind": "rough", "resolution_m": 0.2}, "wavelength_m"),
        ({"kind": "slope", "alpha_deg": [-2.0, 2.0], "beta_deg": 2.0}, "alpha_deg"),
        ({"kind": "slope", "start_x_m": 0.1}, "start_x_m"),
        ({"kind": "mixed", "h_min_m": 0.05, "h_max_m": 0.04}, "h_min_m"),
        ({"kind": "mixed", "segments": True}, "segments"),
        ({"kind": "platform", "directions": [1, 2]}, "directions"),
        ({"kind": "platform", "axis": "z"}, "axis"),
        ({"kind": "flat", "height_m": 0.0}, "height_m"),
    ],
)
def test_parse_errors_are_one_line_naming_the_key(data, key):
    with pytest.raises(ValueError) as err:
        terrain.parse_spec(data, where="terrain")
    msg = str(err.value)
    assert key in msg and "\n" not in msg, msg
    assert isinstance(err.value, terrain.TerrainSpecError)


def test_load_errors_are_one_line(tmp_path):
    for arg, word in (("no_such_course", "no_such_course"), (str(tmp_path / "missing.yaml"), "missing.yaml")):
        with pytest.raises(ValueError) as err:
            terrain.load_spec(arg)
        assert word in str(err.value) and "\n" not in str(err.value)
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: stairs\nheight_m: [0.05, 0.01]\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: terrain\.height_m: reversed range"):
        terrain.load_spec(bad)


# --------------------------------------------------------------------------- draws


@pytest.mark.parametrize("name", CONFIG_NAMES)
def test_same_seed_same_worlds(name):
    spec = terrain.load_spec(name) if name != "rough" else terrain.parse_spec(SMALL_ROUGH)
    m = terrain.build_model(spec)
    mx = mjx.put_model(m)
    (mb_a, ax_a, info_a), (mb_b, _, info_b), (_, _, info_c) = [
        terrain.sample_worlds(spec, m, mx, jax.random.PRNGKey(seed), 3) for seed in (7, 7, 8)]
    assert info_a.keys() == info_b.keys()
    for k in info_a:
        np.testing.assert_array_equal(info_a[k], info_b[k])
    for f in terrain.batched_fields(spec):
        np.testing.assert_array_equal(getattr(mb_a, f), getattr(mb_b, f))
        assert getattr(ax_a, f) == 0
    if any(not r.fixed for r in spec.ranges().values()) or spec.kind == "mixed":
        assert any(not np.array_equal(info_a[k], info_c[k]) for k in info_a)


def test_in_axes_are_none_but_batched_fields():
    spec = terrain.load_spec("mixed")
    _, mb, in_axes, _ = _sample(spec, 2)
    leaves = jax.tree_util.tree_leaves_with_path(in_axes)
    named = {jax.tree_util.keystr(path): leaf for path, leaf in leaves}
    assert {k.strip("."): v for k, v in named.items()} == {f: 0 for f in terrain.batched_fields(spec)}
    for f in terrain.batched_fields(spec):
        assert getattr(mb, f).shape[0] == 2


def test_unbatched_course_fields_agree_across_worlds():
    # slope.yaml fixes alpha, beta and length: the tilted plate is shared, not batched.
    spec = terrain.load_spec("slope")
    m, mb, _, info = _sample(spec, 3)
    assert terrain.batched_fields(spec) == ()
    ids = [m.geom(n).id for n in terrain.piece_geom_names(spec)]
    plate_quat = np.asarray(mb.geom_quat)[ids[1]]
    assert not np.allclose(plate_quat, [1, 0, 0, 0])
    np.testing.assert_allclose(info["alpha_deg"], 5.0, atol=ANGLE_TOL_DEG)


# --------------------------------------------------------------------------- geometry vs C MuJoCo


def test_stair_top_is_at_drawn_height_and_place():
    spec = terrain.load_spec("stairs_random")
    m, mb, _, info = _sample(spec, 4)
    assert len(set(np.round(info["stair_height_m"], 6))) == 4
    for i in range(4):
        terrain.set_world(spec, m, mb, i)
        d = _forward(m)
        x0, h, x1 = info["start_x_m"][i], info["stair_height_m"][i], info["top_end_x_m"][i]
        for y in (-0.3, 0.0, 0.3):
            assert abs(_ray_height(m, d, x0 - 0.01, y)) < HEIGHT_TOL_M
            assert abs(_ray_height(m, d, x0 + 0.01, y) - h) < HEIGHT_TOL_M
            assert abs(_ray_height(m, d, x1 - 0.01, y) - h) < HEIGHT_TOL_M
            assert abs(_ray_height(m, d, x1 + 0.01, y)) < HEIGHT_TOL_M


def test_sphere_dropped_on_stair_rests_at_its_height():
    spec = terrain.parse_spec({"kind": "stairs", "height_m": [0.03, 0.06], "steps": 2,
                               "tread_m": [0.3, 0.4]})
    _, mb, _, info = _sample(spec, 2)
    radius = 0.03
    s = terrain.build_spec(spec)
    probe = s.worldbody.add_body(name="probe", pos=[0.0, 0.5, 1.0], mass=0.5, ipos=[0.0, 0.0, 0.0],
                                 inertia=[2e-4, 2e-4, 2e-4], explicitinertial=True)
    probe.add_freejoint()
    probe.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0],
                   contype=1, conaffinity=0)
    m = terrain.compile_spec(s, spec)
    for i in range(2):
        terrain.set_world(spec, m, mb, i)
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, rc.STAND_KEY_ID)
        top_x = info["start_x_m"][i] + info["tread_m"][i] + 0.5 * info["top_length_m"][i]
        adr = m.jnt_qposadr[m.body("probe").jntadr[0]]
        d.qpos[adr:adr + 3] = [top_x, 0.5, 0.25]
        for _ in range(600):
            mujoco.mj_step(m, d)
        rest = d.qpos[adr + 2] - radius
        assert abs(rest - 2 * info["stair_height_m"][i]) < REST_TOL_M
        assert np.linalg.norm(d.qvel[m.body("probe").dofadr[0]:][:3]) < 1e-2


EDGE_STAND_TILT_DEG = 2.0  # a sole resting on a stair's edge: the capsules sit 4 mm above the sole plane
EDGE_TIP_TILT_DEG = 5.0  # the same sole without its edges, tipped back over the edge onto its heel


def _sole_probe_tilt_deg(with_edges: bool) -> float:
    """A copy of the robot's left sole (its corner spheres and edges), 5 kg with its CoM 5 cm
    ahead of the ankle, set down flat on a 4 cm stair with its heel 4.5 cm past the edge: the
    CoM lies between the edge and the toe, so a rigid sole stands; its tilt after 1 s."""
    spec = terrain.parse_spec({"kind": "stairs", "height_m": 0.04, "start_x_m": 1.0, "steps": 1, "profile": "up"})
    _, mb, _, info = _sample(spec, 1)
    robot = rc.load_model()
    s = terrain.build_spec(spec)
    probe = s.worldbody.add_body(name="probe", pos=[0.0, 0.8, 1.0], mass=5.0, ipos=[0.05, 0.0, -0.05],
                                 inertia=[0.01, 0.02, 0.02], explicitinertial=True)
    probe.add_freejoint()
    ids = list(rc.SOLE_GEOM_IDS[0]) + (list(rc.SOLE_EDGE_GEOM_IDS[0]) if with_edges else [])
    for g in ids:
        probe.add_geom(type=mujoco.mjtGeom(robot.geom_type[g]), size=robot.geom_size[g], pos=robot.geom_pos[g],
                       quat=robot.geom_quat[g], contype=int(robot.geom_contype[g]), conaffinity=0)
    m = terrain.compile_spec(s, spec)
    terrain.set_world(spec, m, mb, 0)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, rc.STAND_KEY_ID)
    adr = m.jnt_qposadr[m.body("probe").jntadr[0]]
    edge_x = float(info["start_x_m"][0])
    d.qpos[adr:adr + 7] = [edge_x + 0.07, 0.8, 0.04 + rc.ANKLE_TO_SOLE_M + 1e-3, 1.0, 0.0, 0.0, 0.0]
    for _ in range(500):
        mujoco.mj_step(m, d)
    w = d.qpos[adr + 3]
    return float(np.degrees(2.0 * np.arccos(min(1.0, abs(w)))))


def test_a_sole_whose_heel_overhangs_a_stair_edge_stands_on_the_edge():
    assert _sole_probe_tilt_deg(with_edges=True) < EDGE_STAND_TILT_DEG
    assert _sole_probe_tilt_deg(with_edges=False) > EDGE_TIP_TILT_DEG


def test_slope_plate_has_drawn_pitch_and_roll():
    spec = terrain.parse_spec({"kind": "slope", "alpha_deg": [-6.0, -2.0], "beta_deg": [-3.0, 3.0],
                               "length_m": [2.0, 4.0]})
    m, mb, _, info = _sample(spec, 4)
    plate = m.geom(terrain.piece_geom_names(spec)[1]).id
    for i in range(4):
        terrain.set_world(spec, m, mb, i)
        d = _forward(m)
        ta, tb = np.tan(np.radians(info["alpha_deg"][i])), np.tan(np.radians(info["beta_deg"][i]))
        normal = d.geom_xmat[plate].reshape(3, 3)[:, 2]
        expect = np.array([-ta, -tb, 1.0]) / np.sqrt(1.0 + ta**2 + tb**2)
        np.testing.assert_allclose(normal, expect, atol=1e-6)
        x = info["start_x_m"][i] + 0.5 * info["ramp_length_m"][i]
        z = _ray_height(m, d, x, 0.0)
        assert abs(_ray_height(m, d, x + 0.1, 0.0) - z - 0.1 * ta) < HEIGHT_TOL_M
        assert abs(_ray_height(m, d, x, 0.1) - z - 0.1 * tb) < HEIGHT_TOL_M
        # No lip at either crease: the surface is continuous across them.
        for xi, level in ((info["start_x_m"][i], 0.0),
                          (info["start_x_m"][i] + info["ramp_length_m"][i], info["plateau_height_m"][i])):
            for y in (-0.3, 0.0, 0.3):
                xc = xi - y * info["tan_skew"][i]
                for dx in (-1e-3, 1e-3):
                    assert abs(_ray_height(m, d, xc + dx, y) - level) < 1e-3 * abs(ta) + HEIGHT_TOL_M


def test_course_surface_matches_terrain_height():
    """Ray casts over a mixed course see exactly the planned surface: no protrusion, no hole."""
    spec = terrain.load_spec("mixed")
    m, mb, _, info = _sample(spec, 3, seed=3)
    rng = np.random.default_rng(0)
    for i in range(3):
        terrain.set_world(spec, m, mb, i)
        d = _forward(m)
        xs, ys = rng.uniform(-1.0, 14.0, 300), rng.uniform(-0.5, 0.5, 300)
        ray = np.array([_ray_height(m, d, x, y) for x, y in zip(xs, ys)])
        planned = np.asarray(terrain.terrain_height(spec, _world(info, i), xs, ys))
        np.testing.assert_allclose(ray, planned, atol=HEIGHT_TOL_M)
        assert np.all(np.abs(info["stair_height_m"][i]) <= spec.params.h_max_m + 1e-7)
        assert np.all(np.abs(info["alpha_deg"][i]) <= spec.params.alpha_max_deg + 1e-5)
        assert np.all(np.abs(info["beta_deg"][i]) <= spec.params.beta_max_deg + 1e-5)


def test_heightfield_amplitude_and_layout():
    spec = terrain.parse_spec(SMALL_ROUGH)
    m, mb, _, info = _sample(spec, 3)
    p = spec.params
    size = m.hfield_size[0]
    base_z = m.geom_pos[m.geom(terrain.build.HFIELD).id][2]
    rows, cols = m.hfield_nrow[0], m.hfield_ncol[0]
    x = m.geom_pos[m.geom(terrain.build.HFIELD).id][0] + np.linspace(-size[0], size[0], cols)
    y = np.linspace(-size[1], size[1], rows)
    for i in range(3):
        heights = base_z + np.asarray(mb.hfield_data[i]).reshape(rows, cols) * size[2]
        np.testing.assert_allclose(np.abs(heights).max(), info["amplitude_m"][i], rtol=1e-5)
        assert np.abs(heights[:, x <= info["start_x_m"][i]]).max() < 1e-6
        assert p.amplitude_m.lo <= info["amplitude_m"][i] <= p.amplitude_m.hi
        planned = terrain.terrain_height(spec, _world(info, i), x[None, :], y[:, None])
        np.testing.assert_allclose(planned, heights, atol=2e-6)
        terrain.set_world(spec, m, mb, i)
        d = _forward(m)
        for r, c in ((3, int(0.8 * cols)), (rows - 4, cols - 5), (rows // 2, int(0.6 * cols))):
            assert abs(_ray_height(m, d, x[c], y[r]) - heights[r, c]) < HEIGHT_TOL_M


def test_platform_pose_follows_rate_times_time():
    spec = terrain.parse_spec({"kind": "platform", "rate_deg_s": [3.0, 8.0], "delay_s": [0.5, 1.0],
                               "segment_s": 2.0, "directions": [1, -1], "mirror": "alternate",
                               "pivot_x_m": [-0.1, 0.1]})
    m, _, _, info = _sample(spec, 4)
    assert m.nmocap == 1
    times = jnp.array([0.2, 1.5, 2.4, 3.0, 6.0])
    motion = jax.jit(jax.vmap(jax.vmap(lambda w, t: terrain.platform_motion(spec, w, t),
                                       in_axes=(None, 0)), in_axes=(0, None)))
    pos, quat = motion(info, times)
    assert pos.shape == (4, 5, 1, 3) and quat.shape == (4, 5, 1, 4)
    for i in range(4):
        rate, delay, sign = info["rate_deg_s"][i], info["delay_s"][i], info["sign"][i]
        assert sign == (-1.0 if i % 2 else 1.0)
        for j, t in enumerate(np.asarray(times)):
            s = max(t - delay, 0.0)
            expect = sign * rate * (min(s, 2.0) - max(s - 2.0, 0.0))
            q = np.asarray(quat[i, j, 0])
            assert abs(q[1]) < 1e-7 and abs(q[3]) < 1e-7
            angle = -np.degrees(2.0 * np.arctan2(q[2], q[0]))  # uphill = negative turn about +y
            assert abs(angle - expect) < 1e-3
        np.testing.assert_allclose(pos[i, :, 0], np.tile([info["pivot_x_m"][i], 0, 0], (5, 1)), atol=1e-7)
    # C MuJoCo with the mocap pose: the plate's top face rises along +x by tan(angle).
    d = mujoco.MjData(m)
    d.mocap_pos[:], d.mocap_quat[:] = np.asarray(pos[0, 2]), np.asarray(quat[0, 2])
    mujoco.mj_forward(m, d)
    angle = float(terrain.platform_angle_deg(spec, _world(info, 0), times[2]))
    lever = 0.3
    z = _ray_height(m, d, info["pivot_x_m"][0] + lever, 0.2)
    assert abs(z - lever * np.tan(np.radians(angle))) < HEIGHT_TOL_M
    for kind in ("flat", "stairs"):
        other = terrain.load_spec(kind)
        p0, q0 = terrain.platform_motion(other, {}, 1.0)
        assert p0.shape == (0, 3) and q0.shape == (0, 4)


# --------------------------------------------------------------------------- one program, many worlds


def test_batched_worlds_differ_without_a_second_compile():
    spec = terrain.load_spec("stairs_random")
    m = terrain.build_model(spec)
    mx = mjx.put_model(m)
    traces = []

    def world(model, qpos, probe_x):
        traces.append(1)  # runs once per trace, i.e. per compile
        d = mjx.make_data(model).replace(qpos=qpos)
        d = jax.lax.fori_loop(0, 3, lambda _, dd: mjx.step(model, dd), d)
        dist, _ = mjx.ray(model, d, jnp.stack([probe_x, 0.0, 1.0]), jnp.array([0.0, 0.0, -1.0]),
                          geomgroup=tuple(TERRAIN_GROUP))
        return 1.0 - dist, d.qpos

    qpos = jnp.tile(jnp.asarray(rc.STAND_QPOS, jnp.float32), (2, 1))
    step = None
    for seed in (0, 1):
        mb, in_axes, info = terrain.sample_worlds(spec, m, mx, jax.random.PRNGKey(seed), 2)
        if step is None:
            step = jax.jit(jax.vmap(world, in_axes=(in_axes, 0, 0)))
        top, q = step(mb, qpos, jnp.asarray(info["start_x_m"] + 0.05))
        np.testing.assert_allclose(top, info["stair_height_m"], atol=HEIGHT_TOL_M)
        assert abs(info["stair_height_m"][0] - info["stair_height_m"][1]) > 1e-3
        assert np.all(np.isfinite(np.asarray(q)))
    assert len(traces) == 1


def test_sampling_cost_4096_worlds():
    """Prints the CPU cost of drawing 4096 worlds per kind (a report, no assertion)."""
    lines = []
    for name in CONFIG_NAMES:
        spec = terrain.load_spec(name)
        m = terrain.build_model(spec)
        mx = mjx.put_model(m)
        t0 = time.perf_counter()
        mb, _, _ = terrain.sample_worlds(spec, m, mx, jax.random.PRNGKey(0), 4096)
        jax.block_until_ready(mb)
        lines.append(f"{name:14s} {time.perf_counter() - t0:7.3f} s  batched: "
                     f"{', '.join(terrain.batched_fields(spec)) or '-'}")
    print("\nsample_worlds, 4096 worlds, CPU:\n" + "\n".join(lines))
