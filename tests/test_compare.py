"""``sb3-iobc compare``: table and plots, models built as train builds them, and nothing lost to kills or torn files."""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sb3_iobc.app import compare
from sb3_iobc.app.cli import main as cli
from sb3_iobc.app.compare import CheckpointWarning, RunSpec, build, run_one, summarize
from sb3_iobc.app.compare import runner as runner_module
from sb3_iobc.app.compare.runner import (
    STATE_MEMBER,
    RunFiles,
    hyperparameters,
    load_checkpoint,
    save_checkpoint,
    source_commit,
)
from sb3_iobc.app.compare.summary import load_runs, run_records, write_table
from sb3_iobc.app.compare.variants import Variant
from sb3_iobc.app.zoo import ConfigError

ROOT = Path(__file__).resolve().parents[1]
ENV = "ReLeGSim-Small-v0"
# Rollouts of 32 env steps and one epoch: every test here trains a few rollouts only.
SMALL = ["n_envs:1", "n_steps:32", "batch_size:32", "n_epochs:1"]
SMALL_HP: dict[str, Any] = {"n_envs": 1, "n_steps": 32, "batch_size": 32, "n_epochs": 1}


def _steps(result: Path) -> list[int]:
    return [row["steps"] for row in json.loads(result.read_text())["rows"]]


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.endswith((".tmp", ".ckpt.zip", ".prev.zip", ".partial.json")))


# ---------------------------------------------------------------------------------------------- the command
def test_compare_smoke_produces_table_and_plots(tmp_path: Path) -> None:
    """CI-sized: two seeds, a tiny budget, real runs, the table and every figure."""
    out = tmp_path / "cmp"
    args = ["--timesteps", "64", "--seeds", "0", "1", "--workers", "2", "--checkpoint-every", "32", "--out", str(out)]
    assert cli(["compare", *args, "--hyperparams", *SMALL]) == 0
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0] == "variant,seed,steps,metric,level,value" and len(rows) > 10
    assert {line.split(",")[0] for line in rows[1:]} == {"iobc", "baseline"}
    for fig in ("fig7_guided_levels", "fig8_performance_index", "fig9_level_reached", "fig10_final_unguided"):
        assert (out / f"{fig}.png").stat().st_size > 5000
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["variants"]["iobc"]["seeds"]) == [0, 1]
    assert np.all(np.array(summary["variants"]["iobc"]["final_max_level"]) >= 1)
    assert _leftovers(out) == []  # checkpoints are removed once a run is finished
    assert cli(["compare", *args]) == 0  # resumable: finished runs are skipped, the summary is rebuilt


def test_compare_policy_kwargs_reach_the_policy() -> None:
    spec = RunSpec("iobc", 0, 256, ENV, "unused", policy_kwargs={"spatial_head": False})
    model, _callbacks, _curriculum = build(spec)
    assert model.policy.decoder.spatial is None
    assert model.policy.lstm_actor.hidden_size == 64  # the config's own policy_kwargs are kept beside the override
    default, _, _ = build(RunSpec("iobc", 0, 256, ENV, "unused"))
    assert default.policy.decoder.spatial is not None


@pytest.mark.parametrize("value", ["0", "-5"])
def test_checkpoint_every_must_be_positive(value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # --summary-only: a build without the check must fail this test, not loop on learn(0) forever.
    with pytest.raises(SystemExit) as exc:
        compare.main(["--checkpoint-every", value, "--out", str(tmp_path), "--summary-only"])
    assert exc.value.code == 2
    assert "--checkpoint-every" in capsys.readouterr().err
    with pytest.raises(ValueError, match="checkpoint_every"):
        RunSpec("iobc", 0, 64, ENV, str(tmp_path), checkpoint_every=int(value))


def test_a_failed_run_does_not_stop_the_others(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A run that raises is reported (exit code 1); the other runs still run and are summarized."""

    def fake_run_one(spec: RunSpec) -> str:
        if spec.seed == 1:
            raise RuntimeError("boom")
        row = {"steps": 32, "max_level": 1, "performance_index": 0.0, "win_rates": {}, "reached_at": {"1": 0}, "beta": 2.0}
        run = {"variant": spec.variant, "paper": "", "seed": spec.seed, "timesteps": 32, "wall_s": 1.0, "rows": [row]}
        (Path(spec.out) / f"{spec.stem}.json").write_text(json.dumps(run))
        return "ok"

    monkeypatch.setattr(compare, "run_one", fake_run_one)
    args = ["--variants", "iobc", "--seeds", "0", "1", "--workers", "1", "--timesteps", "32", "--out", str(tmp_path)]
    assert compare.main(args) == 1
    assert json.loads((tmp_path / "summary.json").read_text())["variants"]["iobc"]["seeds"] == [0]


# ---------------------------------------------------------------------------------------------- the zoo keys
def _vec_wrappers(env: Any) -> list[Any]:
    chain = [env]
    while hasattr(chain[-1], "venv"):
        chain.append(chain[-1].venv)
    return chain


def _env_wrappers(env: Any) -> list[Any]:
    chain = [_vec_wrappers(env)[-1].envs[0]]
    while hasattr(chain[-1], "env"):
        chain.append(chain[-1].env)
    return chain


def _check_normalize_true(model: Any) -> None:
    vec_normalize = model.get_vec_normalize_env()
    assert vec_normalize.norm_obs and vec_normalize.norm_reward
    assert vec_normalize.gamma == model.gamma == 0.99  # rl-zoo normalizes returns with the algorithm's γ


def _check_normalize_kwargs(model: Any) -> None:
    vec_normalize = model.get_vec_normalize_env()
    assert vec_normalize.norm_obs_keys == ["vector"] and not vec_normalize.norm_reward
    assert vec_normalize.gamma == 0.99


def _check_no_normalize(model: Any) -> None:
    assert model.get_vec_normalize_env() is None


def _check_env_wrapper(model: Any) -> None:
    outer, monitor = _env_wrappers(model.get_env())[:2]
    # rl_zoo3 replaces gymnasium.wrappers.TimeLimit by its PatchedTimeLimit on import (in train too).
    assert type(outer).__name__.endswith("TimeLimit") and outer._max_episode_steps == 7
    assert type(monitor).__name__ == "Monitor"  # wrappers go around the Monitor, as in rl-zoo's make_vec_env


def _check_vec_env_wrapper(model: Any) -> None:
    frame_stack = _vec_wrappers(model.get_env())[0]
    assert type(frame_stack).__name__ == "VecFrameStack" and frame_stack.stacked_obs.n_stack == 2


def _check_frame_stack(model: Any) -> None:
    _check_vec_env_wrapper(model)
    assert model.observation_space["vector"].shape == (2 * 191,)


def _check_monitor_kwargs(model: Any) -> None:
    monitor = next(w for w in _env_wrappers(model.get_env()) if type(w).__name__ == "Monitor")
    assert tuple(monitor.info_keywords) == ("level", "is_success")


@pytest.mark.parametrize(
    ("key", "value", "check"),
    [
        ("normalize", True, _check_normalize_true),
        ("normalize", {"norm_obs_keys": ["vector"], "norm_reward": False}, _check_normalize_kwargs),
        ("normalize", False, _check_no_normalize),
        ("env_wrapper", [{"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 7}}], _check_env_wrapper),
        ("vec_env_wrapper", [{"stable_baselines3.common.vec_env.VecFrameStack": {"n_stack": 2}}], _check_vec_env_wrapper),
        ("frame_stack", 2, _check_frame_stack),
        ("monitor_kwargs", {"info_keywords": ["level", "is_success"]}, _check_monitor_kwargs),
    ],
)
def test_zoo_env_keys_mean_what_they_mean_in_train(key: str, value: Any, check: Callable[[Any], None]) -> None:
    """Each key shapes the env as rl-zoo's ExperimentManager (``sb3-iobc train``) does; earlier builds dropped them."""
    model, _, _ = build(RunSpec("baseline", 0, 64, ENV, "unused", extra={**SMALL_HP, key: value}))
    check(model)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("normalize", "dict(norm_obs=False)"),  # rl-zoo would eval it
        ("normalize", {"norm_everything": True}),
        ("normalize", 3),
        ("env_wrapper", "os.system"),
        ("vec_env_wrapper", "stable_baselines3.common.vec_env.VecCheckNan"),  # a real wrapper, not allow-listed
        ("frame_stack", 0),
        ("monitor_kwargs", {"info_keyword": ["level"]}),
        ("monitor_kwargs", {"filename": "monitor.csv"}),
        ("monitor_kwargs", "dict(info_keywords=('level',))"),
    ],
)
def test_zoo_env_keys_that_cannot_be_honoured_are_config_errors(key: str, value: Any) -> None:
    with pytest.raises(ConfigError, match=key):
        hyperparameters(RunSpec("baseline", 0, 64, ENV, "unused", extra={key: value}))


def test_a_bad_override_fails_before_any_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert compare.main(["--hyperparams", "normalize:3", "--timesteps", "32", "--out", str(tmp_path / "o")]) == 2
    assert "normalize" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------- checkpoints
class _Killed(Exception):
    """Stands for a kill right after a checkpoint."""


def _crash_after_saves(monkeypatch: pytest.MonkeyPatch, n: int) -> None:
    """The next run raises right after its ``n``-th checkpoint (later runs are not affected)."""
    calls = [0]

    def save_then_crash(*args: Any, **kwargs: Any) -> None:
        save_checkpoint(*args, **kwargs)
        calls[0] += 1
        if calls[0] == n:
            raise _Killed

    monkeypatch.setattr(runner_module, "save_checkpoint", save_then_crash)


def _state(checkpoint: Path) -> tuple[int, list[int]]:
    """A checkpoint's model step count and the steps of the rows saved with it."""
    with zipfile.ZipFile(checkpoint) as archive:
        num_timesteps = json.loads(archive.read("data"))["num_timesteps"]
        rows = json.loads(archive.read(STATE_MEMBER))["rows"]
    return num_timesteps, [row["steps"] for row in rows]


def test_a_torn_checkpoint_falls_back_to_the_previous_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spec = RunSpec("baseline", 0, 160, ENV, str(tmp_path), checkpoint_every=32, extra=SMALL_HP)
    files = RunFiles(tmp_path, spec.stem)
    _crash_after_saves(monkeypatch, 3)
    with pytest.raises(_Killed):
        run_one(spec)
    # Rows live inside the checkpoint: they end exactly at its model's step count, in the newest and the kept one.
    assert _state(files.checkpoint) == (96, [32, 64, 96])
    assert _state(files.previous) == (64, [32, 64])
    with open(files.checkpoint, "r+b") as f:  # a torn write
        f.truncate(files.checkpoint.stat().st_size // 2)
    with pytest.warns(CheckpointWarning, match="falling back to the previous one"):
        message = run_one(spec)
    assert "resumed from baseline_s0.ckpt.prev.zip at 64 steps" in message
    assert _steps(files.result) == [32, 64, 96, 128, 160]  # no row lost, none twice
    assert _leftovers(tmp_path) == []
    result = json.loads(files.result.read_text())
    versions = result["versions"]  # which installation drew this seed's curve
    keys = {"PyTorch", "Numpy", "Gymnasium", "Stable-Baselines3", "sb3-contrib", "rl_zoo3", "numba", "sb3-iobc"}
    assert keys <= set(versions) and all(isinstance(v, str) and v for v in versions.values())
    # two processes drew this run: the first up to its checkpoint at 64 steps, the resumed one after it
    assert [segment["from_step"] for segment in result["segments"]] == [0, 64]
    assert all(segment["versions"] == versions for segment in result["segments"])
    assert versions.get("sb3-iobc commit") == source_commit()  # this checkout's, or none from a wheel


def test_the_source_commit_is_a_checkouts_and_no_wheels(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``sb3-iobc commit``: the HEAD of a git checkout the package is imported from, marked when modified; nothing
    for a package outside one (an installed wheel), or when git fails."""
    import subprocess

    import sb3_iobc

    repo = tmp_path / "repo"
    (repo / "sb3_iobc").mkdir(parents=True)
    (repo / "sb3_iobc" / "__init__.py").write_text("")
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "x"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()
    monkeypatch.setattr(sb3_iobc, "__file__", str(repo / "sb3_iobc" / "__init__.py"))
    assert source_commit() == head and len(head) == 40
    (repo / "sb3_iobc" / "__init__.py").write_text("x = 1\n")
    assert source_commit() == f"{head}+modified"
    monkeypatch.setattr(sb3_iobc, "__file__", str(tmp_path / "site-packages" / "sb3_iobc" / "__init__.py"))
    assert source_commit() is None  # no .git beside the package: a wheel
    monkeypatch.setattr(sb3_iobc, "__file__", str(repo / "sb3_iobc" / "__init__.py"))
    monkeypatch.setenv("PATH", str(tmp_path / "no-git-here"))
    assert source_commit() is None  # git missing


def test_rows_behind_their_checkpoint_are_never_resumed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An earlier version's checkpoint, its rows file one rollout behind (a kill between the two writes): start over.

    Resuming would lose the row at 64 steps; a model without its rows is no checkpoint.
    """
    spec = RunSpec("baseline", 0, 96, ENV, str(tmp_path), checkpoint_every=32, extra=SMALL_HP)
    files = RunFiles(tmp_path, spec.stem)
    _crash_after_saves(monkeypatch, 2)
    with pytest.raises(_Killed):
        run_one(spec)
    with zipfile.ZipFile(files.checkpoint) as archive:
        members = {name: archive.read(name) for name in archive.namelist() if name != STATE_MEMBER}
        rows = json.loads(archive.read(STATE_MEMBER))["rows"]
    with zipfile.ZipFile(files.checkpoint, "w") as archive:  # the old layout: model only, rows beside it
        for name, data in members.items():
            archive.writestr(name, data)
    files.legacy_partial.write_text(json.dumps({"rows": rows[:-1], "wall_s": 1.0}))
    files.previous.unlink()
    with pytest.warns(CheckpointWarning, match="rows end at 32 steps, the model at 64.*starting over"):
        run_one(spec)
    assert _steps(files.result) == [32, 64, 96]
    assert _leftovers(tmp_path) == []


def test_vecnormalize_statistics_survive_a_checkpoint(tmp_path: Path) -> None:
    spec = RunSpec("baseline", 0, 64, ENV, str(tmp_path), extra={**SMALL_HP, "normalize": {"norm_obs_keys": ["vector"]}})
    model, callbacks, _ = build(spec)
    model.learn(32, callback=callbacks)
    files = RunFiles(tmp_path, spec.stem)
    save_checkpoint(model, [{"steps": model.num_timesteps}], 1.0, files)
    loaded, rows, _ = load_checkpoint(files.checkpoint, build(spec)[0], files.legacy_partial)
    saved, restored = model.get_vec_normalize_env().obs_rms["vector"], loaded.get_vec_normalize_env().obs_rms["vector"]
    assert restored.count == saved.count > 1 and np.array_equal(restored.mean, saved.mean)
    assert np.array_equal(restored.var, saved.var)  # exact: the statistics travel as JSON floats, not rounded
    assert loaded.get_vec_normalize_env().ret_rms.count == model.get_vec_normalize_env().ret_rms.count
    assert rows == [{"steps": 32}] and loaded.num_timesteps == 32


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _wait_for(proc: subprocess.Popen[bytes], condition: Callable[[], bool], timeout: float = 240.0) -> bool:
    """Poll ``condition`` every millisecond or two; False if the process ended first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.001)
    proc.kill()
    raise AssertionError(f"timed out after {timeout} s")


def _signature(path: Path) -> tuple[int, int] | None:
    try:
        stat = path.stat()
    except FileNotFoundError:
        return None
    return stat.st_mtime_ns, stat.st_size


def test_killed_runs_resume_to_the_same_rows(tmp_path: Path) -> None:
    """SIGKILL a real ``python -m sb3_iobc.app.compare`` three times, tear its checkpoint, rerun until it finishes:
    the results table has exactly the rows of an uninterrupted run of the same seed.

    Kills: (1) at a random moment after the first checkpoint, (2) while a checkpoint is being written (its
    temporary file exists), (3) right after a new checkpoint, which is then truncated at a random length (a torn
    write) so the last attempt must fall back to the previous checkpoint.

    What must be identical, and what not: SB3 does not save RNG states nor the envs' episodes, and a resumed run
    resets its envs, so its values after a resume differ from the uninterrupted run's. What must not differ: the
    set of ``steps`` (one row per rollout, no duplicate, no gap) with the level column of every per-step metric, and
    the β column exactly (β is a function of the step count alone). Win-rate rows exist only for levels with
    finished episodes, which depends on the episodes played, so for them only the steps are checked.
    """
    seed = int(os.environ.get("COMPARE_KILL_SEED", random.randrange(2**32)))
    rng = random.Random(seed)
    why = f"(COMPARE_KILL_SEED={seed})"
    args = ["--timesteps", "256", "--seeds", "0", "--variants", "iobc", "--checkpoint-every", "64", "--workers", "1"]
    args += ["--hyperparams", *SMALL]
    out, reference = tmp_path / "killed", tmp_path / "reference"
    files = RunFiles(out, "iobc_s0")
    tmp_checkpoint = files.checkpoint.with_name(files.checkpoint.name + ".tmp")
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}

    procs: list[subprocess.Popen[bytes]] = []

    def start(attempt: int) -> subprocess.Popen[bytes]:
        cmd = [sys.executable, "-m", "sb3_iobc.app.compare", *args, "--out", str(out)]
        with open(tmp_path / f"attempt{attempt}.log", "wb") as log:  # the child keeps its own handle
            procs.append(subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT))
        return procs[-1]

    def kill(proc: subprocess.Popen[bytes]) -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()

    try:
        proc = start(1)
        if _wait_for(proc, files.checkpoint.exists):
            time.sleep(rng.uniform(0.0, 0.5))
        kill(proc)

        proc = start(2)
        _wait_for(proc, tmp_checkpoint.exists)
        kill(proc)

        proc = start(3)
        before = _signature(files.checkpoint)
        _wait_for(proc, lambda: _signature(files.checkpoint) not in (before, None))
        kill(proc)
        if files.checkpoint.exists():
            with open(files.checkpoint, "r+b") as f:
                f.truncate(rng.randrange(1, files.checkpoint.stat().st_size))
        tmp_checkpoint.write_bytes(b"torn")

        proc = start(4)
        assert proc.wait(timeout=300) == 0, (tmp_path / "attempt4.log").read_text() + why
    finally:
        for proc in procs:
            kill(proc)
    log = (tmp_path / "attempt4.log").read_text()
    assert "not a usable checkpoint" in log, log + why

    # The same run in this process, never interrupted (and without figures: only the table is compared).
    run_one(RunSpec("iobc", 0, 256, ENV, str(reference), checkpoint_every=64, extra=SMALL_HP))
    write_table(load_runs(reference), reference / "results.csv")
    killed, uninterrupted = _read_csv(out / "results.csv"), _read_csv(reference / "results.csv")
    for metric in ("max_level", "performance_index", "beta"):
        keys = [(r["variant"], r["seed"], int(r["steps"]), r["level"]) for r in killed if r["metric"] == metric]
        assert len(keys) == len(set(keys)), f"{metric}: duplicated rows {why}"
        assert keys == [(r["variant"], r["seed"], int(r["steps"]), r["level"]) for r in uninterrupted if r["metric"] == metric]
        assert [k[2] for k in keys] == list(range(32, 257, 32)), why
    beta = [(r["steps"], r["value"]) for r in killed if r["metric"] == "beta"]
    assert beta == [(r["steps"], r["value"]) for r in uninterrupted if r["metric"] == "beta"], why
    win_rates = [(int(r["steps"]), r["level"]) for r in killed if r["metric"] == "win_rate"]
    assert len(win_rates) == len(set(win_rates)) and {s for s, _ in win_rates} <= set(range(32, 257, 32)), why
    assert _leftovers(out) == [], why


def test_save_models_keeps_each_trained_model_for_evaluate(tmp_path: Path) -> None:
    """``--save-models``: ``<stem>.zip`` beside the result, the run's final weights and step count; off by default."""
    import gymnasium as gym

    from sb3_iobc import safe_load

    spec = RunSpec("iobc", 0, 64, ENV, str(tmp_path), checkpoint_every=32, extra=SMALL_HP, initial_levels=2, save_model=True)
    run_one(spec)
    files = RunFiles(tmp_path, spec.stem)
    assert files.model.name == "iobc_s0_start2.zip" and _steps(files.result) == [32, 64]
    model: Any = safe_load(files.model, env=gym.make(ENV))
    assert model.num_timesteps == 64 and model.curriculum_state["max_level"] >= 2
    assert cli(["evaluate", str(files.model), "--env", ENV, "--levels", "1", "--episodes", "1"]) == 0
    assert run_one(spec) == f"{spec.stem}: done already"
    without = RunSpec("baseline", 0, 32, ENV, str(tmp_path), extra=SMALL_HP)
    run_one(without)
    assert not RunFiles(tmp_path, without.stem).model.exists()
    asked = RunSpec("baseline", 0, 32, ENV, str(tmp_path), extra=SMALL_HP, save_model=True)
    assert run_one(asked).endswith("(it finished without --save-models; delete baseline_s0.json to train it again)")
    normalized = RunSpec("baseline", 1, 32, ENV, str(tmp_path), extra={**SMALL_HP, "normalize": True}, save_model=True)
    with pytest.raises(ValueError, match="normalizes its env"):
        run_one(normalized)
    assert sorted(p.name for p in tmp_path.glob("*.zip")) == ["iobc_s0_start2.zip"]  # no checkpoint left either


# ---------------------------------------------------------------------------------------------- no empty files
def test_a_run_stopped_before_its_first_rollout_writes_nothing(tmp_path: Path) -> None:
    """Earlier builds looped on learn() and then wrote a result without rows."""
    stop = {"stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes": {"max_episodes": 1}}
    short = {"gymnasium.wrappers.TimeLimit": {"max_episode_steps": 4}}  # the first episode ends inside the first rollout
    extra = {**SMALL_HP, "callback": [stop], "env_wrapper": [short]}
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="nothing to record"):
        run_one(RunSpec("baseline", 0, 64, ENV, str(out), checkpoint_every=32, extra=extra))
    assert not out.exists() or list(out.iterdir()) == []


def test_a_torn_result_is_run_again_and_never_summarized(tmp_path: Path) -> None:
    (tmp_path / "baseline_s0.json").write_text("")  # a kill in the middle of an earlier version's final write
    (tmp_path / "baseline_s1.json").write_text(json.dumps({"variant": "baseline", "seed": 1, "rows": []}))
    with pytest.warns(CheckpointWarning, match="not a finished run"):
        run_one(RunSpec("baseline", 0, 32, ENV, str(tmp_path), extra=SMALL_HP))
    assert _steps(tmp_path / "baseline_s0.json") == [32]
    with pytest.warns(UserWarning, match="baseline_s1.json: skipped"):
        summary = summarize(tmp_path)
    assert summary["variants"]["baseline"]["seeds"] == [0]


def test_a_failing_figure_leaves_no_partial_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    row = {"steps": 32, "max_level": 1, "performance_index": 0.1, "win_rates": {"1": 0.5}, "reached_at": {"1": 0}, "beta": 1.0}
    run = {"variant": "iobc", "paper": "", "seed": 0, "timesteps": 32, "wall_s": 1.0, "rows": [row]}
    (tmp_path / "iobc_s0.json").write_text(json.dumps(run))

    def savefig_then_fail(self: Any, fname: Any, *args: Any, **kwargs: Any) -> None:
        if isinstance(fname, str | Path):
            Path(fname).write_bytes(b"\x89PNG half")
        else:
            fname.write(b"\x89PNG half")
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", savefig_then_fail)
    with pytest.raises(OSError, match="disk full"):
        summarize(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["iobc_s0.json", "results.csv", "summary.json"]
    assert json.loads((tmp_path / "summary.json").read_text())["variants"]["iobc"]["seeds"] == [0]


def test_initial_levels_reach_the_curriculum_callback(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--initial-levels`` (the paper's 3-level start) overrides the config's CurriculumCallback, in every arm."""
    curriculum = "sb3_iobc.callbacks.CurriculumCallback"

    def kwargs(variant: str, **spec: Any) -> dict[str, Any]:
        callbacks = hyperparameters(RunSpec(variant, 0, 30000, ENV, "unused", **spec))["callback"]
        return next(entry[curriculum] for entry in callbacks if curriculum in entry)

    assert kwargs("iobc")["initial_levels"] == 1  # the CPU config's
    assert kwargs("iobc", initial_levels=3)["initial_levels"] == kwargs("baseline", initial_levels=3)["initial_levels"] == 3
    assert kwargs("iobc", initial_levels=3)["window"] == kwargs("iobc")["window"]  # the rest of the config's kept
    assert RunSpec("iobc", 0, 64, ENV, "unused", initial_levels=3).stem == "iobc_s0_start3"  # never mixed with:
    assert RunSpec("iobc", 0, 64, ENV, "unused").stem == "iobc_s0"
    with pytest.raises(ValueError, match="initial_levels must be at least 1"):
        RunSpec("iobc", 0, 64, ENV, "unused", initial_levels=0)
    with pytest.raises(ConfigError, match="initial_levels=3 given, but the entry has no CurriculumCallback"):
        hyperparameters(RunSpec("iobc", 0, 64, "ReLeGSim-Small-Level3-v0", "unused", initial_levels=3))
    with pytest.raises(SystemExit):
        compare.main(["--initial-levels", "0", "--out", str(tmp_path / "o")])
    assert "--initial-levels must be at least 1" in capsys.readouterr().err


def test_an_arms_beta_schedule_reaches_its_beta_callback() -> None:
    """A variant's ``beta_schedule`` (e.g. the adaptive rule) is applied over the config's, beside its decay length."""
    beta = "sb3_iobc.callbacks.BetaScheduleCallback"

    def kwargs(variant: str) -> dict[str, Any]:
        callbacks = hyperparameters(RunSpec(variant, 0, 30000, ENV, "unused"))["callback"]
        return next(entry[beta] for entry in callbacks if beta in entry)

    adaptive, linear = kwargs("adaptive_beta"), kwargs("iobc")
    assert adaptive["schedule"] == "adaptive" and adaptive["decay_steps"] == linear["decay_steps"] == 15000
    assert adaptive["guide_win_rates"][3] == pytest.approx(0.52)
    assert "schedule" not in linear or linear["schedule"] != "adaptive"
    floor = kwargs("consistent_short_floor")  # a floor instead of 0, the decay length of consistent_short
    assert floor["final_beta"] == 0.25 and floor["decay_steps"] == kwargs("consistent_short")["decay_steps"] == 7500
    fixed = kwargs("consistent_floor_20k")  # the same floor with a decay length that is not scaled by the budget
    assert fixed["final_beta"] == 0.25 and fixed["decay_steps"] == 20000
    reversible = kwargs("consistent_reversible_20k")  # the adaptive rule, per level and reversible, 20 k steps
    assert reversible["schedule"] == "adaptive" and reversible["decay_steps"] == 20000
    assert reversible["per_level"] is True and reversible["reversible"] is True
    assert reversible["guide_win_rates"] == adaptive["guide_win_rates"] and reversible.get("final_beta", 0.0) == 0.0


def test_an_arm_that_names_its_decay_length_twice_is_refused() -> None:
    """decay_fraction and beta_schedule's decay_steps both set the decay length; the runner would let the fraction
    win without a word, so the arm is refused where it is written, naming both."""
    with pytest.raises(ValueError, match=r"arm 'twice': .*decay_fraction=0\.5.*decay_steps=20000.*not both"):
        Variant("twice", "iobc_ppo_lstm", decay_fraction=0.5, beta_schedule=(("decay_steps", 20000),))
    Variant("once", "iobc_ppo_lstm", decay_fraction=0.5, beta_schedule=(("final_beta", 0.25),))  # other keys: fine


def test_the_fixed_decay_floor_arm_is_the_floor_arm_at_80k_and_keeps_its_decay_past_it() -> None:
    """``consistent_floor_20k`` extends ``consistent_short_floor``'s 80 k-step runs to longer budgets: the same
    hyperparameters at 80 k, its β clock unchanged at 160 k (where the fractional arm would decay over 40 k)."""

    def hp(variant: str, steps: int) -> dict[str, Any]:
        return hyperparameters(RunSpec(variant, 0, steps, ENV, "unused", initial_levels=3))

    assert hp("consistent_floor_20k", 80000) == hp("consistent_short_floor", 80000)
    longer, fractional = hp("consistent_floor_20k", 160000), hp("consistent_short_floor", 160000)
    assert longer["callback"][0]["sb3_iobc.callbacks.BetaScheduleCallback"]["decay_steps"] == 20000
    assert fractional["callback"][0]["sb3_iobc.callbacks.BetaScheduleCallback"]["decay_steps"] == 40000


def test_an_arms_curriculum_arguments_reach_its_curriculum_callback() -> None:
    """A variant's ``curriculum`` (``consistent_short_share``'s guided share) is applied over the config's, beside
    ``--initial-levels``; the other arms keep the config's."""
    curriculum = "sb3_iobc.callbacks.CurriculumCallback"

    def kwargs(variant: str) -> dict[str, Any]:
        callbacks = hyperparameters(RunSpec(variant, 0, 30000, ENV, "unused", initial_levels=3))["callback"]
        return next(entry[curriculum] for entry in callbacks if curriculum in entry)

    shared, plain = kwargs("consistent_short_share"), kwargs("consistent_short")
    assert shared["guided_share"] == 0.7 and "guided_share" not in plain
    assert shared["initial_levels"] == plain["initial_levels"] == 3 and shared["window"] == plain["window"]


@pytest.mark.parametrize(
    ("arm", "key", "value"),
    [
        # the curriculum keeps the guided levels at 70 % once unguided ones open: the same run until level 4 opens
        ("consistent_reversible_20k_share", "guided_share", 0.7),
        # the policy that passed level 3 becomes its guide: the same run until level 3 is passed
        ("consistent_reversible_20k_self", "self_guide_levels", (3,)),
    ],
)
def test_a_reversible_arms_variant_changes_one_curriculum_argument(arm: str, key: str, value: Any) -> None:
    """``consistent_reversible_20k_share`` and ``_self`` each change one thing against ``consistent_reversible_20k``,
    one CurriculumCallback argument."""

    def hp(variant: str) -> dict[str, Any]:
        return hyperparameters(RunSpec(variant, 0, 160000, ENV, "unused", initial_levels=3))

    changed, plain = hp(arm), hp("consistent_reversible_20k")
    curriculum = "sb3_iobc.callbacks.CurriculumCallback"
    for config in (changed, plain):
        entry = next(e for e in config["callback"] if curriculum in e)
        config["callback"] = [e for e in config["callback"] if e is not entry]
        config["_curriculum"] = entry[curriculum]
    assert changed["_curriculum"].pop(key) == value and key not in plain["_curriculum"]
    assert changed == plain


def test_the_measured_copy_arm_adds_one_callback_whose_eval_env_is_the_runs() -> None:
    """``consistent_reversible_20k_self_eval`` is ``_self`` with a LevelGuideEvalCallback; build gives that callback
    one env made as the run's (the same spaces), on which it measures a copy of the policy on level 3."""
    from sb3_iobc.callbacks import LevelGuideEvalCallback

    def hp(variant: str) -> dict[str, Any]:
        return hyperparameters(RunSpec(variant, 0, 160000, ENV, "unused", initial_levels=3))

    measured, plain = hp("consistent_reversible_20k_self_eval"), hp("consistent_reversible_20k_self")
    name = "sb3_iobc.callbacks.LevelGuideEvalCallback"
    assert measured["callback"][-1] == {name: {"levels": (3,), "eval_freq": 10000, "n_eval_episodes": 100}}
    measured["callback"] = measured["callback"][:-1]
    assert measured == plain
    spec = RunSpec("consistent_reversible_20k_self_eval", 0, 64, ENV, "unused", extra=SMALL_HP, initial_levels=3)
    model, callbacks, _ = build(spec)
    callback = next(c for c in callbacks if isinstance(c, LevelGuideEvalCallback))
    model.set_level_guide(3)
    callback.init_callback(model)
    assert callback.eval_env.num_envs == 1 and callback.eval_env.observation_space == model.observation_space
    played, trained = callback.eval_env.envs[0].unwrapped, model.env.envs[0].unwrapped
    assert played.guide_entry_points == trained.guide_entry_points  # the run's env_kwargs (the arm's guides)
    assert played.guide_entry_points[3] == "rule_agents:ConsistentFlankingAttackAgent"
    callback.n_eval_episodes = 10  # the arm's 100, fewer for the test's time
    wins, n = callback.measure(model.level_guide_policies["3"], 3)
    assert n == 10 and 0 <= wins <= n


def test_an_arm_whose_callback_is_missing_or_misnamed_is_refused(tmp_path, monkeypatch) -> None:
    """An arm's callback arguments are merged after the config check: a name its callback does not take, or an
    entry without that callback (they would be dropped without a word), are ConfigErrors naming the arm."""
    from sb3_iobc.app.compare import variants

    config = tmp_path / "plain.yml"  # the ppo_lstm entry without its CurriculumCallback
    config.write_text(
        f"{ENV}:\n  policy: MultiInputLstmPolicy\n  n_envs: 1\n  n_steps: 16\n  batch_size: 16\n  n_timesteps: 64\n"
    )
    with pytest.raises(ConfigError, match="arm 'consistent_short_share': curriculum arguments given, but the entry has "
                                          "no CurriculumCallback; arm 'consistent_short_share': decay_fraction given, "
                                          "but the entry has no BetaScheduleCallback"):  # fmt: skip
        hyperparameters(RunSpec("consistent_short_share", 0, 64, ENV, "unused", config=str(config)))
    with pytest.raises(ConfigError, match="decay_fraction given, but the entry has no BetaScheduleCallback"):
        hyperparameters(RunSpec("iobc", 0, 64, ENV, "unused", config=str(config)))
    typo = variants.Variant("typo", "iobc_ppo_lstm", curriculum=(("guided_shares", 0.7),))
    monkeypatch.setitem(variants.VARIANTS, "typo", typo)  # the runner's table is the same dict
    with pytest.raises(ConfigError, match=r"arm 'typo': curriculum names \['guided_shares'\], which "
                                          "CurriculumCallback does not take"):  # fmt: skip
        hyperparameters(RunSpec("typo", 0, 64, ENV, "unused"))


def test_run_records_are_the_results_only(tmp_path) -> None:
    """The files every reader of a compare folder takes as its runs: results, not an earlier version's rows beside a
    checkpoint, nor the checkpoints, models and measurements that share the folder."""
    for name in ("iobc_s0.json", "baseline_s1_start3.json", "iobc_s0.partial.json", "iobc_s0.ckpt.zip", "iobc_s0.zip",
                 "summary.json", "results.csv"):  # fmt: skip
        (tmp_path / name).write_text("{}")
    (tmp_path / "final_eval").mkdir()
    (tmp_path / "final_eval" / "iobc_s0.json").write_text("{}")
    assert [p.name for p in run_records(tmp_path)] == ["baseline_s1_start3.json", "iobc_s0.json"]
