"""Population studies: seeded reproducibility, the scaling law, config validation, retry bookkeeping,
resumability (interrupt + resume == uninterrupted, bit for bit), refusal of a foreign run dir, CLI,
and the dask.distributed backend (same files as the serial one; clear error without the extra)."""

import dataclasses
import json
import os
import sys

import numpy as np
import pandas as pd
import pytest

import neckjax as nj
from neckjax.studies import population as pop
from neckjax.studies.population import batch
from neckjax.cli.main import main

# Tiny and short: 4 members in 2 chunks, 50 ms with 20-40 ms pulses (one compile for the file).
TINY = {
    "study": {"n": 4, "chunk_size": 2, "seed": 7},
    "model": {"t_end": 0.05, "n_save": 26},
    "crash": {"duration_mean": 0.03, "duration_sd": 0.005, "duration_range": [0.02, 0.04]},
}
TINY_TOML = """
[study]
n = 4
chunk_size = 2
seed = 7
[model]
t_end = 0.05
n_save = 26
[crash]
duration_mean = 0.03
duration_sd = 0.005
duration_range = [0.02, 0.04]
"""


def test_sampling_is_seeded_and_bit_reproducible():
    cfg = pop.validate_config({"study": {"n": 64, "seed": 3}})
    a, b = pop.sample(cfg), pop.sample(pop.validate_config({"study": {"n": 64, "seed": 3}}))
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])  # bit-identical, not just close
    c = pop.sample(pop.validate_config({"study": {"n": 64, "seed": 4}}))
    assert not np.array_equal(a["stature"], c["stature"])
    # draws respect the configured truncation and the sex split
    male, female = ~a["female"], a["female"]
    assert 0 < female.sum() < 64
    assert np.all((a["stature"][male] >= 1.50) & (a["stature"][male] <= 2.05))
    assert np.all((a["mass"][female] >= 38.0) & (a["mass"][female] <= 150.0))
    assert np.all((a["duration"] >= 0.06) & (a["duration"] <= 0.15)) and np.all(a["rear"])
    assert np.all(a["stiffness_factor"] > 0) and a["stiffness_factor"].shape == (64, 8)


def test_scaling_law_by_hand():
    cfg = pop.validate_config({"study": {"n": 2}})
    nom = nj.sagittal()
    one = np.ones((2, 8))
    members = {
        "member": np.arange(2), "stature": np.array([1.75, 1.925]), "mass": np.array([78.0, 93.6]),
        "stiffness_factor": one, "damping_factor": np.array([one[0], 2 * one[1]]),
    }  # fmt: skip
    p = pop.member_params(nom, members, cfg)
    # member 0 is the reference size: the nominal set, unchanged
    for f in ("length", "mass", "inertia", "A_flex", "A_ext", "c_rot", "B_ext", "lim_ext"):
        np.testing.assert_allclose(getattr(p, f)[0], getattr(nom, f), rtol=1e-14)
    # member 1: λ_L = 1.925/1.75 = 1.1, λ_m = 93.6/78 = 1.2
    np.testing.assert_allclose(p.length[1], nom.length * 1.1, rtol=1e-13)
    np.testing.assert_allclose(p.mass[1, -1], 4.7 * 1.2, rtol=1e-13)  # head 5.64 kg
    np.testing.assert_allclose(p.inertia[1], nom.inertia * 1.2 * 1.1**2, rtol=1e-13)
    np.testing.assert_allclose(p.A_flex[1], nom.A_flex * 1.1**3, rtol=1e-13)  # 1.331
    np.testing.assert_allclose(p.B_flex[1], nom.B_flex, rtol=0)
    # damping ∝ λ_L^2.5 λ_m^0.5 × factor 2: 1.1^2.5 · 1.2^0.5 · 2 = 1.26906 · 1.09545 · 2
    np.testing.assert_allclose(p.c_rot[1], 1.5 * 1.1**2.5 * 1.2**0.5 * 2, rtol=1e-13)
    np.testing.assert_allclose(p.lim_flex[1], nom.lim_flex, rtol=0)


@pytest.mark.parametrize(
    "raw, match",
    [
        ({"occupant": {"male": {"stature_sd": -0.01}}}, "stature_sd must be a finite number >= 0"),
        ({"occupant": {"female": {"mass_range": [20.0, 90.0]}}}, r"female.mass_range must be a \[min, max\] pair >= 30 and <= 250 \[kg\]"),
        ({"occupant": {"male": {"mass_mean": 300.0}}}, "mass_mean = 300.0 .* outside"),
        ({"crash": {"delta_v_sd": -1.0}}, "delta_v_sd must be"),
        ({"crash": {"delta_vee": 3.0}}, "unknown key 'delta_vee' in \\[crash\\]"),
        ({"occupant": {"male": {"height": 1.8}}}, "unknown key\\(s\\) in \\[occupant.male\\]"),
        ({"cohort": {}}, "unknown section"),
        ({"study": {"n": 0}}, "study.n"),
        ({"occupant": {"female_fraction": 1.5}}, "female_fraction"),
        ({"variability": {"damping_log_sd": -0.1}}, "damping_log_sd"),
        ({"crash": {"duration_range": [0.05, 0.4]}}, "below model.t_end"),
        ({"solver": {"max_steps": 0}}, "max_steps"),
    ],
)
def test_bad_configs_raise_clear_errors(raw, match):
    with pytest.raises(ValueError, match=match):
        pop.validate_config(raw, source="study.toml")


def test_load_config_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="population config not found"):
        pop.load_config(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[study\nn = 3")
    with pytest.raises(ValueError, match="not valid TOML"):
        pop.load_config(bad)
    cfg = pop.load_config(os.path.join(os.path.dirname(__file__), "..", "studies", "rear_population.toml"))
    assert cfg.study.n == 1000 and cfg.occupant.female.mass_mean == 77.5
    assert cfg["female"]["mass_mean"] == 77.5  # the resolved dictionary, for older scripts


def test_failed_members_are_retried_then_marked_never_abort(monkeypatch):
    """Bookkeeping of run_chunk with a stand-in solver: members fail by head mass."""
    cfg = pop.validate_config({"study": {"n": 5, "chunk_size": 4, "seed": 1}})
    first_steps = cfg.solver.max_steps

    def fake_chunk_fn(cfg_, rtol, atol, max_steps):
        retry = max_steps != first_steps

        def fn(params, pulses):
            head = np.asarray(params.mass[:, -1])
            limit = 5.6 if retry else 4.6  # the retry rescues heads up to 5.6 kg
            return {"NIC": head * (10.0 if retry else 1.0),
                    "result": np.where(head > limit, 4, 0).astype(np.int32),
                    "num_steps": np.full(head.shape, 100 if retry else 10)}  # fmt: skip

        return fn

    monkeypatch.setattr(batch, "chunk_fn", fake_chunk_fn)
    members = pop.sample(cfg)
    members["mass"] = np.array([70.0, 80.0, 90.0, 100.0, 60.0])  # head 4.22, 4.82, 5.42, 6.03 kg
    runner = pop.ChunkRunner(cfg)
    res = runner.run_chunk(members, np.arange(4))
    assert list(res["status"]) == ["ok", "retried", "retried", "failed"]
    head = 4.7 * members["mass"][:4] / 78.0
    np.testing.assert_allclose(res["NIC"][:3], [head[0], 10 * head[1], 10 * head[2]])
    assert np.isnan(res["NIC"][3]) and res["result"][3] == 4 and res["num_steps"][3] == 100
    # a short last chunk (1 member, padded inside) comes back with exactly its own row
    last = runner.run_chunk(members, np.arange(4, 5))
    assert list(last["status"]) == ["ok"] and last["NIC"].shape == (1,)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    cfg = pop.validate_config(TINY)
    out = tmp_path_factory.mktemp("full")
    state = pop.run(cfg, out, progress=False, backend="serial")  # the reference for other backends
    assert state == {"chunks": 2, "done": 2, "computed": 2, "complete": True}
    return cfg, out, pop.load_results(out)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_full_run_results(full_run):
    cfg, out, df = full_run
    assert list(df["member"]) == [0, 1, 2, 3]
    assert set(df["status"]) <= {"ok", "retried"}
    assert np.all(np.isfinite(df[["NIC", "Nij", "Nkm", "IVNIC"]].to_numpy()))
    assert np.all(df["NIC"] > 0) and np.all(df["num_steps"] > 0)
    assert np.all(np.isfinite(df["NIC_front"])) and np.all(df["NIC_front"] != df["NIC"])
    # inputs are stored next to outputs and match the sampler
    m = pop.sample(cfg)
    np.testing.assert_array_equal(df["stature"], m["stature"])
    np.testing.assert_array_equal(df["damping_factor_7"], m["damping_factor"][:, 7])
    # NIC of member 0 equals a direct, unbatched simulate of the same occupant and pulse
    p0 = pop.member_params(pop.nominal_params(cfg), m, cfg, [0])
    import jax

    from neckjax.metrics import injury

    p0 = jax.tree_util.tree_map(lambda x: x[0], p0)
    pulse = jax.tree_util.tree_map(lambda x: x[0], pop.member_pulses(m, cfg, [0]))
    so = cfg.solver
    r = nj.simulate(p0, pulse, t_end=0.05, n_save=26, rtol=so.rtol, atol=so.atol)
    # batched vs unbatched adaptive solves agree to the solver tolerance, not bit for bit
    assert float(injury.nic(r)) == pytest.approx(df["NIC"][0], rel=10 * so.rtol)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_interrupted_then_resumed_equals_uninterrupted(full_run, tmp_path, capsys):
    cfg, _, df_full = full_run
    first = pop.run(cfg, tmp_path, progress=False, max_chunks=1, backend="serial")  # "killed"
    assert first == {"chunks": 2, "done": 1, "computed": 1, "complete": False}
    chunk0 = tmp_path / "chunks" / "chunk_00000.parquet"
    stamp = chunk0.stat().st_mtime_ns
    (tmp_path / "chunks" / ".chunk_00001.parquet.junk.tmp").write_bytes(b"half-written")
    capsys.readouterr()
    second = pop.run(cfg, tmp_path, progress=True, backend="serial")
    assert second == {"chunks": 2, "done": 2, "computed": 1, "complete": True}  # only the missing one
    # not a terminal (captured): one plain line per chunk, no progress-bar redraws
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "chunk 1 done (2 members), 2/2 chunks" in err and "\r" not in err
    assert chunk0.stat().st_mtime_ns == stamp  # finished chunk not recomputed
    pd.testing.assert_frame_equal(pop.load_results(tmp_path), df_full, check_exact=True)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_foreign_run_directory_is_refused(full_run):
    cfg, out, _ = full_run
    other = pop.validate_config({**TINY, "study": {**TINY["study"], "seed": 8}})
    with pytest.raises(ValueError, match="different configuration.*refusing to mix"):
        pop.run(other, out, progress=False)
    assert json.loads((out / "config.json").read_text())["hash"] == pop.config_hash(cfg)
    assert pop.config_hash(other) != pop.config_hash(cfg)


def test_run_directory_of_another_program_is_refused(tmp_path, monkeypatch):
    """The loop-kernel mode and the criteria method are recorded in config.json: a resume under
    another (or from a record without one) is refused, naming the file and the way out."""
    from neckjax.studies.population import batch

    cfg = pop.validate_config(TINY)
    pop.prepare_run_dir(cfg, tmp_path)
    record = json.loads((tmp_path / "config.json").read_text())
    assert record["program"] == batch.program_record(cfg)
    pop.prepare_run_dir(cfg, tmp_path)  # the same program resumes
    other = {**record["program"], "loop_kernel": not record["program"]["loop_kernel"]}
    monkeypatch.setattr(batch, "program_record", lambda c: other)
    with pytest.raises(ValueError, match=r"config\.json: its chunks were computed by another "
                                         r"program.*NECKJAX_LOOP_KERNELS"):
        pop.prepare_run_dir(cfg, tmp_path)
    monkeypatch.undo()
    del record["program"]  # a directory written before the record existed
    (tmp_path / "config.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match="not recorded: an older neckjax"):
        pop.prepare_run_dir(cfg, tmp_path)


@pytest.mark.e2e
@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_process_pool_records_a_failed_chunk_and_writes_the_others(full_run, tmp_path):
    """A chunk whose task raises in a worker process is left unwritten and named in the error
    raised at the end; the other chunks are written, byte for byte as the serial backend's."""
    from neckjax.studies.population import executors

    cfg, out, _ = full_run
    members = pop.sample(cfg)
    good = pop.chunk_members(cfg, members)
    chunks = [good[0], np.array([], dtype=int), good[1]]  # chunk 1 has no members: run_chunk raises
    (tmp_path / "chunks").mkdir()
    bar = pop.Progress(3, 0, "processes", False)
    with pytest.raises(RuntimeError, match=r"(?s)1 chunk\(s\) failed in worker processes \(first: "
                                           r"chunk 1\).*IndexError"):
        executors.run_processes(cfg, tmp_path, members, chunks, [0, 1, 2], bar, 2)
    assert not (tmp_path / "chunks" / "chunk_00001.parquet").exists()
    for k, ref in ((0, 0), (2, 1)):
        assert (tmp_path / "chunks" / f"chunk_{k:05d}.parquet").read_bytes() == (
            out / "chunks" / f"chunk_{ref:05d}.parquet").read_bytes()


@pytest.mark.e2e
@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_cli_population_writes_results_and_summary(full_run, tmp_path, capsys):
    _, _, df_full = full_run
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text(TINY_TOML)
    out = tmp_path / "run"
    # the worker-process backend (what `auto` picks on a multi-core machine): 2 workers, 1 chunk each
    assert main(["population", str(cfg_file), "--out", str(out), "--no-progress", "--backend",
                 "processes", "--workers", "2"]) == 0  # fmt: skip
    df = pd.read_parquet(out / "results.parquet")
    # TOML path == dict path, and worker processes == the serial backend, bit for bit
    pd.testing.assert_frame_equal(df, df_full, check_exact=True)
    for k in range(2):
        name = f"chunk_{k:05d}.parquet"
        pd.testing.assert_frame_equal(pd.read_parquet(out / "chunks" / name),
                                      pd.read_parquet(full_run[1] / "chunks" / name), check_exact=True)
        # the files themselves, byte for byte
        assert (out / "chunks" / name).read_bytes() == (full_run[1] / "chunks" / name).read_bytes()
    assert not list((out / "chunks").glob(".*.tmp"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["members"] == 4 and summary["n_failed"] == 0
    assert summary["P(NIC>15)"] == pytest.approx(float((df_full["NIC"] > 15).mean()))
    assert (out / "distributions.png").stat().st_size > 10_000
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY_TOML.replace("seed = 7", "seed = 7\nsneed = 1"))
    assert main(["population", str(bad), "--out", str(tmp_path / "b"), "--no-progress"]) == 2
    assert "unknown key 'sneed'" in capsys.readouterr().err


@pytest.mark.slow
def test_real_solver_failure_is_retried_or_reported(tmp_path):
    """max_steps = 16 fails every member; the retry budget rescues them, or they are reported."""
    base = {**TINY, "study": {"n": 2, "chunk_size": 2, "seed": 7}}
    rescued = pop.validate_config({**base, "solver": {"max_steps": 16, "retry_max_steps": 16384}})
    pop.run(rescued, tmp_path / "a", progress=False)
    df = pop.load_results(tmp_path / "a")
    assert list(df["status"]) == ["retried", "retried"] and np.all(np.isfinite(df["NIC"]))
    hopeless = pop.validate_config({**base, "solver": {"max_steps": 16, "retry_max_steps": 16}})
    state = pop.run(hopeless, tmp_path / "b", progress=False)
    assert state["complete"]
    df = pop.load_results(tmp_path / "b")
    assert list(df["status"]) == ["failed", "failed"] and df["NIC"].isna().all()
    assert pop.summarise(df)["n_failed"] == 2


def test_override_revalidates_a_resolved_config():
    cfg = pop.validate_config(TINY)
    assert pop.override(cfg, study={"n": 3})["study"]["n"] == 3
    custom = pop.override(cfg, occupant={"female": {"mass_sd": 5.0}})
    changed = pop.override(custom, occupant={"female": {"mass_mean": 60.0}})
    assert changed["female"]["mass_mean"] == 60.0 and changed["female"]["mass_sd"] == 5.0  # kept
    with pytest.raises(ValueError, match="study.n"):
        pop.override(cfg, study={"n": -1})
    with pytest.raises(ValueError, match="mass_sd must be"):
        pop.override(cfg, occupant={"male": {"mass_sd": -2.0}})


def test_corrupt_chunk_names_the_file_to_delete(full_run, tmp_path, capsys):
    """A truncated chunk file (or one holding other members) stops resume and loading with a
    message naming the file to delete; deleting it recomputes just that chunk."""
    import shutil

    cfg, out, df_full = full_run
    run_dir = tmp_path / "run"
    shutil.copytree(out, run_dir)
    chunk1 = run_dir / "chunks" / "chunk_00001.parquet"
    chunk1.write_bytes(chunk1.read_bytes()[:300])  # truncated
    with pytest.raises(pop.CorruptChunkError, match=r"chunk_00001\.parquet: unreadable or truncated.*delete this file"):
        pop.run(cfg, run_dir, progress=False, backend="serial")
    with pytest.raises(pop.CorruptChunkError, match=r"chunk_00001\.parquet.*delete this file"):
        pop.load_results(run_dir)
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text(TINY_TOML)
    assert main(["population", str(cfg_file), "--out", str(run_dir), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert str(chunk1) in err and "delete this file" in err and "Traceback" not in err
    shutil.copy(run_dir / "chunks" / "chunk_00000.parquet", chunk1)  # whole, but other members
    with pytest.raises(pop.CorruptChunkError, match=r"chunk_00001\.parquet: holds 2 members other"):
        pop.run(cfg, run_dir, progress=False, backend="serial")
    chunk1.unlink()
    assert pop.run(cfg, run_dir, progress=False, backend="serial")["computed"] == 1
    pd.testing.assert_frame_equal(pop.load_results(run_dir), df_full, check_exact=True)


def test_progress_bar_on_a_terminal_only():
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    log, tty = io.StringIO(), Tty()
    for stream in (log, tty):
        bar = pop.Progress(3, 1, "serial", True, stream=stream)
        bar.update(1, 50)
        bar.update(2, 50)
        bar.close()
    assert log.getvalue().splitlines() == [
        line for line in log.getvalue().splitlines() if line.startswith("population (serial): chunk")
    ] and len(log.getvalue().splitlines()) == 2 and "3/3 chunks" in log.getvalue()
    assert "chunk 2 done" not in tty.getvalue() and "3/3" in tty.getvalue()  # tqdm's bar instead
    quiet = io.StringIO()
    bar = pop.Progress(3, 0, "serial", False, stream=quiet)
    bar.update(0, 50)
    assert quiet.getvalue() == ""


def test_typed_config_object():
    cfg = pop.validate_config(TINY, source="tiny.toml")
    assert isinstance(cfg, pop.PopulationConfig) and cfg.source == "tiny.toml"
    assert cfg.study.n == 4 and cfg.model.t_end == 0.05 and cfg.crash.duration_range == (0.02, 0.04)
    assert isinstance(cfg.occupant.male, pop.SexConfig) and cfg.solver.solver == "rodas5p"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.study.n = 5
    # the resolved dictionary round-trips, and leaves out the run keys added later while they
    # are at their default (old run directories keep their hash)
    d = cfg.to_dict()
    assert "solver" not in d["solver"] and d["female"]["stature_range"] == [1.40, 1.90]
    assert not {"gravity", "muscles"} & set(d["model"]) and "dt0" not in d["solver"]
    raw = {k: v for k, v in d.items() if k not in ("male", "female")}
    raw["occupant"] = {**d["occupant"], "male": d["male"], "female": d["female"]}
    assert pop.validate_config(raw) == cfg.replace(source="config")
    assert cfg.replace(solver={"solver": "rodas5p"}).hash == cfg.hash  # the default, named
    named = cfg.replace(solver={"solver": "rodas4"}, model={"muscles": "reflex"})
    assert named.solver.solver == "rodas4" and named.to_dict()["solver"]["solver"] == "rodas4"
    assert named.run.muscles == "reflex" and named.to_dict()["model"]["muscles"] == "reflex"
    assert named.hash != cfg.hash and cfg.replace(study={"n": 4}).hash == cfg.hash
    # wrong types name the file and the key instead of failing later in a comparison
    for raw, match in (({"occupant": {"female_fraction": "half"}}, "occupant.female_fraction must be a finite number"),
                       ({"model": {"t_end": "0.3"}}, r"model.t_end must be a finite number > 0 and <= 2 \[s\]"),
                       ({"crash": {"delta_v_range": [1.0, "8"]}}, r"crash.delta_v_range must be a \[min, max\] pair >= 0 and <= 30 \[m/s\]"),
                       ({"solver": {"solver": 5}}, r"solver.solver must be one of \['rodas5p'"),
                       ({"solver": {"rtol": True}}, "solver.rtol must be a finite number"),
                       ({"model": {"model": "3dof"}}, "model.model must be one of")):  # fmt: skip
        with pytest.raises(ValueError, match="^tiny.toml: " + match):
            pop.validate_config({**TINY, **raw}, source="tiny.toml")


def test_run_config_reaches_simulate(monkeypatch):
    """The study's RunConfig (solver name included) is what the chunk passes to ``simulate``, for
    the first pass and, with tighter tolerances, for the retry."""
    import neckjax.simulation.simulate
    from neckjax.simulation.config import RunConfig

    seen = []

    class Traced(Exception):
        pass

    def fake_simulate(*args, **kwargs):
        seen.append(kwargs)
        raise Traced

    monkeypatch.setattr(neckjax.simulation.simulate, "simulate", fake_simulate)
    cfg = pop.validate_config(TINY)
    m = pop.sample(cfg)
    params = pop.member_params(pop.nominal_params(cfg), m, cfg, [0, 1])
    pulses = pop.member_pulses(m, cfg, [0, 1])
    run = RunConfig(solver="rodas4", max_steps=100)
    fn = pop.compiled_chunk_fn.__wrapped__(run, 0.05, 26)
    with pytest.raises(Traced):
        fn(params, pulses)
    assert seen[-1]["config"] == run
    calls = []
    monkeypatch.setattr(batch, "compiled_chunk_fn", lambda *a: calls.append(a))
    named = cfg.replace(solver={"solver": "rodas4"})
    pop.ChunkRunner(named)
    so = named.solver
    assert [c[0] for c in calls] == [named.run, named.run.replace(  # first pass and retry
        rtol=so.rtol * so.retry_rtol_factor, atol=so.atol * so.retry_rtol_factor,
        max_steps=so.retry_max_steps)]


def test_chunks_group_similar_delta_v_and_cover_every_member_once():
    cfg = pop.validate_config({"study": {"n": 23, "chunk_size": 5, "seed": 2, "group_by": "delta_v"}})
    m = pop.sample(cfg)
    chunks = pop.chunk_members(cfg, m)
    assert [len(c) for c in chunks] == [5, 5, 5, 5, 3]
    np.testing.assert_array_equal(np.sort(np.concatenate(chunks)), np.arange(23))
    for a, b in zip(chunks, chunks[1:]):
        assert m["delta_v"][a].max() <= m["delta_v"][b].min()
    by_cost = pop.chunk_members(pop.override(cfg, study={"group_by": "cost"}), m)
    cost = pop.predicted_cost(m)
    # more severe (Δv), shorter, smaller and less damped members cost more
    base = {"delta_v": np.array([4.0]), "duration": np.array([0.1]), "stature": np.array([1.75]),
            "damping_factor": np.ones((1, 8))}  # fmt: skip
    for key, value in (("delta_v", 5.0), ("duration", 0.08), ("stature", 1.6)):
        assert pop.predicted_cost({**base, key: np.array([value])}) > pop.predicted_cost(base)
    assert pop.predicted_cost({**base, "damping_factor": np.full((1, 8), 0.8)}) > pop.predicted_cost(base)
    np.testing.assert_array_equal(np.sort(np.concatenate(by_cost)), np.arange(23))
    for a, b in zip(by_cost, by_cost[1:]):
        assert cost[a].max() <= cost[b].min()
    assert pop.validate_config({}).study.group_by == "cost"  # the default
    assert pop.submission_order([0, 3, 1, 4]) == [4, 3, 1, 0]  # most expensive first
    plain = pop.chunk_members(pop.override(cfg, study={"group_by": "none"}), m)
    np.testing.assert_array_equal(plain[1], np.arange(5, 10))
    with pytest.raises(ValueError, match="group_by"):
        pop.override(cfg, study={"group_by": "mass"})


# ---- dask.distributed backend ----------------------------------------------------------------
SIX = {**TINY, "study": {**TINY["study"], "n": 6}}  # 3 chunks of 2


@pytest.mark.e2e  # ~25 s (starting a LocalCluster); dask is an optional extra
def test_dask_backend_resumes_and_writes_the_serial_results(tmp_path):
    """A run interrupted on the serial backend is finished by dask tasks on a LocalCluster (one
    worker process, to keep it short: each worker compiles once): the finished chunk is skipped,
    the other two run as tasks, and every file holds exactly what the serial backend writes."""
    pytest.importorskip("distributed")
    cfg = pop.validate_config(SIX)
    serial = pop.run(cfg, tmp_path / "serial", progress=False, backend="serial")
    assert serial["complete"] and serial["chunks"] == 3
    out = tmp_path / "dask"
    assert pop.run(cfg, out, progress=False, max_chunks=1)["done"] == 1
    chunk0 = out / "chunks" / "chunk_00000.parquet"
    stamp = chunk0.stat().st_mtime_ns
    state = pop.run(cfg, out, progress=False, backend="dask", n_workers=1)
    assert state == {"chunks": 3, "done": 3, "computed": 2, "complete": True}
    assert chunk0.stat().st_mtime_ns == stamp  # not recomputed
    for k in range(3):
        name = f"chunk_{k:05d}.parquet"
        a = pd.read_parquet(tmp_path / "serial" / "chunks" / name)
        b = pd.read_parquet(out / "chunks" / name)
        pd.testing.assert_frame_equal(b, a, check_exact=True)  # bit for bit, status included
    df = pop.load_results(out)
    assert list(df["member"]) == list(range(6)) and set(df["status"]) <= {"ok", "retried"}
    assert not list((out / "chunks").glob(".*.tmp"))  # no half-written files left behind
    # a finished run submits nothing (and starts no cluster)
    assert pop.run(cfg, out, progress=False, backend="dask")["computed"] == 0


def test_dask_backend_errors_are_clear(tmp_path, monkeypatch, capsys):
    cfg = pop.validate_config(TINY)
    with pytest.raises(ValueError, match="backend must be one of"):
        pop.run(cfg, tmp_path / "a", backend="spark")
    with pytest.raises(ValueError, match="scheduler needs backend='dask'"):
        pop.run(cfg, tmp_path / "a", backend="serial", scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ValueError, match="n_workers needs backend"):
        pop.run(cfg, tmp_path / "a", backend="serial", n_workers=2)
    with pytest.raises(ValueError, match="n_workers must be"):
        pop.run(cfg, tmp_path / "a", backend="dask", n_workers=0)
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    with pytest.raises(pop.MissingExtraError, match=r"pip install 'neckjax\[dask\]'"):
        pop.run(cfg, tmp_path / "a", backend="dask")
    assert not (tmp_path / "a").exists()  # refused before touching the run directory
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text(TINY_TOML)
    assert main(["population", str(cfg_file), "--out", str(tmp_path / "b"), "--backend", "dask",
                 "--no-progress"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "needs dask.distributed" in err and "extra 'dask'" in err
    assert main(["population", str(cfg_file), "--out", str(tmp_path / "b"), "--workers", "2",
                 "--backend", "serial", "--no-progress"]) == 2  # fmt: skip
    assert "need --backend processes or dask" in capsys.readouterr().err


@pytest.mark.e2e
def test_cli_dask_scheduler_address(full_run, tmp_path):
    """``--scheduler ADDRESS``: the two chunks run on an existing 2-worker cluster (one per worker
    process, in parallel); results equal the serial run."""
    distributed = pytest.importorskip("distributed")
    _, _, df_full = full_run
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text(TINY_TOML)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        out = tmp_path / "run"
        assert main(["population", str(cfg_file), "--out", str(out), "--scheduler",
                     cluster.scheduler_address, "--no-progress", "--no-plots"]) == 0  # fmt: skip
    pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet"), df_full, check_exact=True)
    assert json.loads((out / "summary.json").read_text())["members"] == 4
