"""bhr6p report: reports of a real tiny rollout, a real tiny sweep (with a small robustness
envelope), a tuning folder and a reproduce folder; every page opened in headless Chromium, which
must load every image without a script or console error; bad input gets one error line.

Everything runs in this process.  The rollout and the sweep have the shapes that
tests/test_sim.py and tests/test_sweep.py compile (the sweep's compiled program stays in memory
for test_sweep.py, the rollout's is shared through JAX's persistent cache); the envelope is two
compiled programs of one chunk each (the sweep's hierarchical set with the stabilizer, the paper's
hierarchy and the baselines without).  Without Chromium the page checks skip, unless BHR6P_REQUIRE_CHROMIUM=1
(as in CI), where they fail; BHR6P_REQUIRE_RENDERING=1 makes the snapshots mandatory too.
"""
import contextlib
import dataclasses
import io
import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
import yaml

from bhr6p_jax import cli
from bhr6p_jax.experiments import envelope
from bhr6p_jax.report import analysis

ENVELOPE = ["--envelope-levels", "2", "--envelope-worlds", "1", "--envelope-rounds", "1", "--envelope-seconds", "1"]
SWEEP = {  # tests/test_sweep.py's TINY sweep
    "parameters": {
        "holding.z.k1": {"low": 5.0e5, "high": 8.0e6, "scale": "log"},
        "compliance.z.k1": {"low": 1.0e7, "high": 1.0e8},
    },
    "method": "sobol",
    "candidates": 3,
    "worlds": 2,
    "seconds": 0.5,
    "seed": 0,
    "terrain": "flat",
    "speed_kmh": 4.09,
    "controller": "hierarchical",
    "chunk_worlds": 5,
}
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
REQUIRE_CHROMIUM = os.environ.get("BHR6P_REQUIRE_CHROMIUM") == "1"
REQUIRE_RENDERING = os.environ.get("BHR6P_REQUIRE_RENDERING") == "1"


def _main(*args) -> str:
    """``bhr6p ARGS`` in this process (compiled programs stay in memory for later tests): stdout."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main([str(a) for a in args])
    assert rc == 0, f"bhr6p {' '.join(map(str, args))} exited {rc}"
    return out.getvalue()


@pytest.fixture(scope="module")
def rollout(tmp_path_factory):
    out = tmp_path_factory.mktemp("rollout") / "run"
    _main("rollout", "--controller", "position", "--batch", "2", "--seconds", "1", "--json", "--quiet", "--out", out)
    data = json.loads(_main("report", out, "--no-envelope", "--json", "--quiet"))
    return out, data


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    path = root / "tiny.yaml"
    path.write_text(yaml.safe_dump(SWEEP, sort_keys=False))
    out = root / "out"
    _main("sweep", path, "--out", out, "--quiet")
    html = root / "pages" / "tiny.html"
    data = json.loads(_main("report", out, "--out", html, "--json", "--quiet", *ENVELOPE))
    return out, html, data


def test_sweep_report(sweep):
    out, html, data = sweep
    assert data == json.loads(html.with_suffix(".json").read_text())
    assert data["kind"] == "sweep" and data["summary"]["candidates"] == SWEEP["candidates"]
    for name in data["figures"]:
        assert (html.parent / name).is_file()
    for name in ("envelope", "sensitivity", "pareto", "impact_peaks", "falls", "traces_typical", "traces_worst"):
        assert f"tiny_{name}.png" in data["figures"]
    env = data["envelope"]
    labels = [s["label"] for s in env["sets"]]
    assert labels == ["best (sweep)", "paper", "spring_damper", "position"]
    assert len(env["table"]) == len(labels) * len(envelope.AXES)
    # A sweep's config has no engine section: the heading hold keeps its default (on).
    assert env["heading"]["gain_per_s"] == 3.0
    axes = {a.name: a for a in envelope.AXES}
    for row in env["table"]:
        a = axes[row["axis"]]
        assert row["levels"] == [a.easy, a.hard] and row["worlds"] == [1, 1]
        if row["edge"] is not None:
            assert row["edge"] in row["levels"]
    assert [s["parameter"] for s in data["sensitivity"]] == list(SWEEP["parameters"])
    assert data["pareto"] and all(p["fall_rate"] >= 0.0 for p in data["pareto"])
    assert {"typical", "worst"} <= set(data["traces"])
    page = html.read_text()
    gifs = [f for f in data["figures"] if f.endswith(".gif")]  # the worst world's clip
    assert page.count('src="data:image/png;base64,') == len(data["figures"]) - len(gifs)
    assert page.count('src="data:image/gif;base64,') == len(gifs)
    if data["snapshots"]["rendered"]:
        assert "tiny_snapshots.png" in data["figures"]
    else:
        assert not REQUIRE_RENDERING, data["snapshots"]["reason"]
        assert "snapshots not rendered: " in page and data["snapshots"]["reason"] in " ".join(data["notes"])


def test_rollout_report(rollout):
    out, data = rollout
    summary = json.loads((out / "summary.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert data["kind"] == "rollout" and data["summary"] == summary
    weight = summary["impact_peak_n"]["max"] / summary["impact_peak_body_weights"]["max"]
    peaks = data["impact_peak_body_weights"]["rollout (position on flat)"]
    assert peaks["count"] == 2
    assert peaks["max"] == pytest.approx(max(metrics["impact_peak_n"]) / weight, rel=1e-6)
    assert data["envelope"] is None
    assert "the robustness envelope was skipped (--no-envelope)" in data["notes"]
    assert data["traces"]["worst"]["world"] in (0, 1)
    assert (out / "report.html").is_file() and (out / "report.json").is_file()


def _tune_folder(root: Path, iteration=True) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    head = ("iteration," if iteration else "") + "loss,impact_p95_bw,step_size,comment"
    rows = [f"{i}," * iteration + f"{3.0 - 0.2 * i},{1.8 - 0.05 * i},{0.1 / (i + 1)},step {i}" for i in range(5)]
    (root / "learning_curve.csv").write_text("\n".join([head, *rows]) + "\n")
    (root / "summary.json").write_text(json.dumps({"iterations": 5, "loss": 2.2}))
    (root / "tuned.yaml").write_text("controller:\n  holding.z.k1: 3.0e+6\n")
    return root


def test_tune_report_plots_every_numeric_column(tmp_path, capsys):
    folder = _tune_folder(tmp_path / "tune")
    assert cli.main(["report", str(folder), "--no-envelope", "--json", "--quiet"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["kind"] == "tune" and data["figures"] == ["report_learning_curves.png"]
    curve = data["learning_curve"]
    assert curve["x"] == "iteration" and curve["points"] == 5
    assert list(curve["columns"]) == ["loss", "impact_p95_bw", "step_size"]
    assert curve["columns"]["loss"]["last"] == pytest.approx(2.2)
    # Without an iteration column the rows are plotted in order, with a note.
    folder = _tune_folder(tmp_path / "tune2", iteration=False)
    assert cli.main(["report", str(folder), "--no-envelope", "--json", "--quiet"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["learning_curve"]["x"] == "row"
    assert any("no iteration column" in n for n in data["notes"])


def test_reproduce_report_embeds_its_figures(tmp_path, capsys):
    out = tmp_path / "reproduce"
    assert cli.main(["reproduce", "fig9", "--out", str(out), "--quiet", "--json"]) == 0
    capsys.readouterr()
    assert cli.main(["report", str(out), "--no-envelope", "--quiet"]) == 0
    page = (out / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == 1 and 'alt="fig9.png"' in page


def test_reproduce_reports_the_paper_controller_beside_hierarchical(tmp_path, monkeypatch):
    """Every experiment gives ``paper``'s numbers beside ``ours`` (``hierarchical``, which alone
    decides ``reached``); ``paper`` takes the config's hierarchy parameters, the baselines not.
    A stand-in rollout (no physics) where ``paper`` falls in one world and ``hierarchical`` never."""
    from types import SimpleNamespace

    from bhr6p_jax import config as config_lib
    from bhr6p_jax.experiments import reproduce

    runs = []
    peak = {"hierarchical": 500.0, "paper": 600.0, "spring_damper": 1000.0, "position": 1500.0}
    base = config_lib.build({"controller": {"holding.z.k1": 2.0e6}}, {"run.batch": 4})
    # Fig. 10's landing foot: its own peak is reported beside the largest of either foot's.
    *_, landing = reproduce.stair_landing_window_s(dataclasses.replace(base.gait, speed_kmh=4.09),
                                                   min(base.run.seconds, 5.0), max(reproduce.FIG10_TERRAIN["start_x_m"]))

    def fake_run(cfg, show_progress):
        name, n = cfg.run.controller, cfg.run.batch
        runs.append((name, dict(cfg.controller)))
        window = np.full((n, 2), peak[name])
        window[:, landing] = 0.5 * peak[name]
        res = SimpleNamespace(metrics={"impact_peak_n": np.full(n, 2.0 * peak[name]),
                                       "window_peak_fz_n": window, "fall_time_s": np.full(n, np.inf)},
                              terrain={"sign": np.where(np.arange(n) % 2 == 0, 1.0, -1.0)})
        falls = int(name == "paper")
        return res, {"fall_rate": falls / n, "worlds": n, "falls": falls, "speed_kmh": 4.0, "zmp_rms_m": 0.01,
                     "force_rms_n": 10.0}

    monkeypatch.setattr(reproduce, "_run", fake_run)
    results = reproduce.run("all", base, 4, tmp_path, show_progress=False)
    assert {name for name, _ in runs} == {"hierarchical", "paper", "spring_damper", "position"}
    assert all(bool(over) == (name in ("hierarchical", "paper")) for name, over in runs)
    assert [name for name, _ in runs].count("paper") == 3  # fig10, fig12, table2
    rows = reproduce.table_rows(results)
    assert all(r["paper_controller"] for r in rows)
    assert results["fig10"]["values"]["paper_reduction_pct"] == pytest.approx(40.0)
    assert "-40.0 %" in results["fig10"]["paper_controller"]
    assert results["fig10"]["values"]["landing_foot_peak_median_n"]["hierarchical"] == 250.0
    assert results["table2"]["values"]["paper_fall_rate"] == 0.25 and results["table2"]["reached"]
    assert "paper_toe_up_deg" in results["fig12"]["values"]
    assert reproduce.format_table(results).splitlines()[0].split() == list(reproduce.COLUMNS)


def _bad_sweep(tmp_path: Path, csv: str) -> Path:
    d = tmp_path / "sweep"
    d.mkdir()
    (d / "sweep.yaml").write_text(yaml.safe_dump(SWEEP))
    (d / "results.csv").write_text(csv)
    return d


@pytest.mark.parametrize("case, message", [
    ("missing", "results folder not found"),
    ("unknown", "not a rollout, sweep, tune or reproduce results folder"),
    ("ragged_csv", "results.csv: line 2 has 3 fields"),
    ("text_in_csv", "results.csv: line 2, column score: not a number"),
    ("bad_curve", "learning_curve.csv: line 3 has 1 field"),
    ("bad_json", "summary.json: not valid JSON"),
    ("bad_out", "--out: expected a file name ending in .html"),
    ("bad_levels", "envelope levels: 1 is outside"),
])
def test_bad_input_is_one_error_line(tmp_path, capsys, case, message):
    head = "candidate,holding.z.k1,fall_rate,diverged,impact_peak_bw_p95,score,feasible\n"
    args = []
    if case == "missing":
        folder = tmp_path / "nothing"
    elif case == "unknown":
        folder = tmp_path
        (tmp_path / "notes.txt").write_text("hello")
    elif case == "ragged_csv":
        folder = _bad_sweep(tmp_path, "candidate,fall_rate\n0,0.1,3\n")
    elif case == "text_in_csv":
        folder = _bad_sweep(tmp_path, head + "0,1e6,0.0,0.0,1.2,abc,true\n")
    elif case == "bad_curve":
        folder = tmp_path
        (tmp_path / "learning_curve.csv").write_text("iteration,loss\n0,1.0\n1\n")
    elif case == "bad_json":
        folder = tmp_path
        (tmp_path / "metrics.json").write_text("{}")
        (tmp_path / "summary.json").write_text("{not json")
    elif case == "bad_out":
        folder = _tune_folder(tmp_path / "tune")
        args = ["--out", str(tmp_path / "report.txt")]
    else:
        folder = _tune_folder(tmp_path / "tune")
        args = ["--envelope-levels", "1"]
    assert cli.main(["report", str(folder), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and message in err, err


# -- pure reductions ---------------------------------------------------------------------------


def test_envelope_edge_is_the_last_level_passing_with_every_easier_one():
    levels = np.array([0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0])
    ok = np.array([1, 1, 1, 1, 1, 0, 1, 1], bool)  # 2.0 fails; 3.0 passing again does not count
    e = envelope.edge(levels, ok)
    assert e["edge"] == 1.0 and e["first_fail"] == 2.0 and e["survived"] == [2, 2, 1, 2]
    assert envelope.edge(levels, np.zeros(8, bool))["edge"] is None
    e = envelope.edge(levels, np.ones(8, bool))
    assert e["edge"] == 3.0 and e["first_fail"] is None


def test_envelope_sets_and_their_engine_programs():
    """``paper`` and the baselines run without the stabilizer and the heading hold, the folder's
    ``hierarchical`` set with them: two programs where such a set is among them, else one."""
    import dataclasses

    from bhr6p_jax.control import heading
    from bhr6p_jax.sim import engine, randomize

    base = envelope.parameter_sets(None)
    assert [(s.label, s.controller) for s in base] == [
        ("paper", "paper"), ("spring_damper", "spring_damper"), ("position", "position")]
    sets = envelope.parameter_sets("best (sweep)", "hierarchical", {"holding.z.k1": 2.0e6})
    assert [s.controller for s in sets] == ["hierarchical", "paper", "spring_damper", "position"]
    assert sets[0].overrides_dict == {"holding.z.k1": 2.0e6}
    # The folder's own parameters under ``paper`` are the paper's set; under ``hierarchical``
    # they are not (the stabilizer walks with them).
    assert [s.label for s in envelope.parameter_sets("tuned", "paper", {})] == [
        "tuned = paper", "spring_damper", "position"]
    assert len(envelope.parameter_sets("tuned", "hierarchical", {})) == 4
    assert [int(envelope.select_params(s).which) for s in sets] == [0, 0, 1, 2]

    ecfg = engine.EngineConfig(heading=heading.HeadingConfig(gain_per_s=3.0))
    programs, per_set = envelope.engine_programs(sets, ecfg)
    assert per_set.tolist() == [0, 1, 1, 1]
    # every program carries the push axis's one push; otherwise the sets' own engine settings
    assert dataclasses.replace(programs[0], randomize=ecfg.randomize) == ecfg
    assert programs[0].randomize.push.count == 1 and not programs[0].randomize.model_on
    assert programs[1].stabilizer.on is False and not programs[1].heading.on
    programs, per_set = envelope.engine_programs(base, ecfg)
    assert per_set.tolist() == [0, 0, 0] and programs[0].stabilizer.on is False
    # a randomization is a program of its own, for every set under it
    real = randomize.load("realistic")
    both = envelope.with_presets(base, [real, randomize.OFF])
    assert [s.label for s in both] == ["paper", "spring_damper", "position",
                                       "paper [realistic]", "spring_damper [realistic]", "position [realistic]"]
    programs, per_set = envelope.engine_programs(both, ecfg)
    assert per_set.tolist() == [0, 0, 0, 1, 1, 1] and programs[1].randomize.model_on


def test_envelope_puts_each_program_s_worlds_back_in_place(monkeypatch):
    """Worlds split over two programs and padded chunks come back in their own order: a stand-in
    rollout (no physics) reports per world its controller branch, whether its program runs the
    stabilizer, and its terrain."""
    import jax.numpy as jnp

    from bhr6p_jax.planning import GaitConfig
    from bhr6p_jax.sim import batch, engine

    class Out(NamedTuple):
        fallen: jnp.ndarray
        diverged: jnp.ndarray
        which: jnp.ndarray
        stabilized: jnp.ndarray
        terrain: jnp.ndarray

    def fake_rollout(mj_model, controller, cfg, model_in_axes=None, step_with_info=None):
        def rollout(m, plan, params, inits):
            which = params.which
            n = which.shape[0]
            metrics = Out(fallen=which == 2, diverged=jnp.zeros(n, bool), which=which,
                          stabilized=jnp.full(n, cfg.stabilizer.on),
                          terrain=jnp.broadcast_to(jnp.mean(m.hfield_data), (n,)))
            return engine.Rollout(metrics, {"x": jnp.zeros((n, 2))})

        return rollout

    monkeypatch.setattr(engine, "make_rollout", fake_rollout)
    # The stand-in programs bypass the shared cache of compiled programs: none is taken from it,
    # and none is left in it for later envelopes.
    monkeypatch.setattr(batch, "cached", lambda key, build: build())
    sets = envelope.parameter_sets("best (sweep)", "hierarchical", {"holding.z.k1": 2.0e6})
    opts = envelope.Options(levels=2, worlds=1, rounds=2, seconds=0.5, chunk_worlds=3)
    res = envelope.run(sets, GaitConfig(speed_kmh=4.09), opts, show_progress=False)
    for r in res.rounds:
        controllers = np.array([sets[i].controller for i in r.set_idx])
        assert r.metrics["which"].tolist() == [envelope.branch(c) for c in controllers]
        assert r.metrics["stabilized"].tolist() == (controllers == "hierarchical").tolist()
        np.testing.assert_allclose(r.metrics["terrain"], r.hfield_data.mean(axis=1), rtol=1e-6)
    edges = {(row["set"], row["axis"]): row["edge"] for row in res.table}
    assert all(edges[("position", a.name)] is None for a in envelope.AXES)
    assert all(edges[("paper", a.name)] is not None for a in envelope.AXES)


def test_pareto_front_and_fall_causes():
    x = np.array([0.0, 0.0, 0.5, 0.2, 1.0])
    y = np.array([2.0, 1.5, 1.0, 1.6, 0.9])
    assert analysis.pareto_front(x, y).tolist() == [1, 2, 4]
    tilt = 0.6
    quat_fwd = [np.cos(0.4), 0.0, np.sin(0.4), 0.0]  # 0.8 rad about +y: the trunk tips forward
    quat_left = [np.cos(0.4), -np.sin(0.4), 0.0, 0.0]  # about -x: tips to the left (+y)
    traces = {"time_s": np.tile([0.0, 0.5, 1.0], (4, 1)),
              "pelvis_quat": np.array([[[1.0, 0, 0, 0], [1.0, 0, 0, 0], q] for q in
                                       (quat_fwd, quat_left, [1.0, 0, 0, 0], [1.0, 0, 0, 0])])}
    metrics = {"fallen": np.array([True, True, True, False]), "diverged": np.array([False, False, False, False]),
               "fall_time_s": np.array([0.9, 0.9, 0.9, np.inf])}
    assert analysis.fall_causes(metrics, traces, tilt) == ["forward", "left", "collapse", None]


def test_no_offscreen_library_is_a_one_line_reason(monkeypatch):
    from bhr6p_jax.report import snapshots

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(snapshots.ctypes.util, "find_library", lambda name: None)
    gl, reason = snapshots.gl_backend()
    assert gl is None and "\n" not in reason and "apt-get install libosmesa6" in reason


# -- the pages in a browser --------------------------------------------------------------------

PROBE_HEAD = ("<script>window.__errors=[];window.addEventListener('error',function(e){window.__errors.push("
              "String(e.message||(e.target&&(e.target.alt||e.target.src))||e.type).slice(0,120));},true);"
              "var __ce=console.error;console.error=function(){window.__errors.push('console.error: '+"
              "Array.from(arguments).join(' '));__ce.apply(console,arguments);};</script>")
PROBE_TAIL = ("<script>window.addEventListener('load',function(){var imgs=Array.from(document.images);"
              "var bad=imgs.filter(function(i){return !(i.complete&&i.naturalWidth>0);}).map(function(i){"
              "return i.alt;});var o=document.createElement('pre');o.id='__check';o.textContent="
              "JSON.stringify({images:imgs.length,broken:bad,errors:window.__errors});"
              "document.body.appendChild(o);});</script>")


def _browser_check(page: Path, tmp_path: Path, corrupt: bool = False) -> dict:
    """Open a copy of ``page`` (with a probe script added) in headless Chromium: images, broken, errors."""
    if CHROMIUM is None:
        if REQUIRE_CHROMIUM:
            pytest.fail("BHR6P_REQUIRE_CHROMIUM=1 but chromium is not installed")
        pytest.skip("chromium is not installed (Debian: apt-get install chromium)")
    text = page.read_text()
    if corrupt:
        text = text.replace("base64,iVBOR", "base64,AAAAA", 1)
    text = text.replace("<head>", "<head>" + PROBE_HEAD, 1).replace("</body>", PROBE_TAIL + "</body>", 1)
    probe = tmp_path / f"probe_{page.stem}.html"
    probe.write_text(text)
    res = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom",
                          "--virtual-time-budget=10000", probe.as_uri()], capture_output=True, text=True, timeout=120)
    found = re.search(r'<pre id="__check">(.*?)</pre>', res.stdout, re.S)
    assert found, f"chromium did not run the probe (exit {res.returncode}): {res.stderr[-500:]}"
    return json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))


def test_pages_load_every_image_without_errors(sweep, rollout, tmp_path):
    pages = [sweep[1], rollout[0] / "report.html"]
    for page in pages:
        check = _browser_check(page, tmp_path)
        assert check["images"] == page.read_text().count("<img ") > 0
        assert check["broken"] == [] and check["errors"] == [], (page.name, check)
    # The probe sees a broken image: the check is not vacuous.
    bad = _browser_check(pages[1], tmp_path, corrupt=True)
    assert len(bad["broken"]) == 1
