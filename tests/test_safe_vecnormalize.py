"""safe_load_vecnormalize: SB3's VecNormalize files come back as VecNormalize.load gives them, and a file that would
run code when unpickled is refused before anything runs."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import relegsim_env  # noqa: F401  (registers the envs)
from sb3_iobc.common.safe_load import CheckpointError, UnsafeCheckpointError
from sb3_iobc.common.safe_vecnormalize import safe_load_vecnormalize


def _stepped(env_id: str, **kwargs) -> VecNormalize:
    """A VecNormalize whose statistics have moved off their initial values."""
    venv = VecNormalize(make_vec_env(env_id, n_envs=2, seed=0), **kwargs)
    venv.reset()
    venv.action_space.seed(0)
    for _ in range(30):
        venv.step(np.stack([venv.action_space.sample() for _ in range(2)]))
    return venv


def _assert_same(a: VecNormalize, b: VecNormalize) -> None:
    for name in ("training", "norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs_keys"):
        assert getattr(a, name) == getattr(b, name), name
    pairs = [(a.ret_rms, b.ret_rms)]
    if a.norm_obs:
        if isinstance(a.obs_rms, dict):
            assert sorted(a.obs_rms) == sorted(b.obs_rms)
            pairs += [(a.obs_rms[k], b.obs_rms[k]) for k in a.obs_rms]
        else:
            pairs.append((a.obs_rms, b.obs_rms))
    for x, y in pairs:
        np.testing.assert_array_equal(x.mean, y.mean)
        np.testing.assert_array_equal(x.var, y.var)
        assert x.count == y.count


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("CartPole-v1", {}),
        ("CartPole-v1", {"norm_obs": False, "gamma": 0.9, "clip_obs": 5.0, "training": False}),
        ("ReLeGSim-Small-Level1-v0", {"norm_obs_keys": ["vector"]}),  # Dict observations, one key normalized
    ],
)
def test_same_as_sb3_load(tmp_path: Path, env_id: str, kwargs: dict) -> None:
    saved = _stepped(env_id, **kwargs)
    saved.save(tmp_path / "vecnormalize.pkl")
    theirs = VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), make_vec_env(env_id, n_envs=2, seed=1))
    ours = safe_load_vecnormalize(tmp_path / "vecnormalize.pkl", make_vec_env(env_id, n_envs=2, seed=1))
    _assert_same(ours, theirs)
    _assert_same(ours, saved)
    # ... and it normalizes the same observations the same way (without stepping: a training VecNormalize's reset
    # would update its statistics).
    raw = make_vec_env(env_id, n_envs=2, seed=2).reset()
    expected, got = theirs.normalize_obs(raw), ours.normalize_obs(raw)
    for key in raw if isinstance(raw, dict) else [None]:
        np.testing.assert_array_equal(got if key is None else got[key], expected if key is None else expected[key])


class _Payload:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_payload_is_refused_and_never_run(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    saved = _stepped("CartPole-v1")
    saved.__dict__["clip_obs"] = _Payload(str(marker))  # a crafted file: one field that runs a command when unpickled
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps(saved))
    with open(tmp_path / "evil2.pkl", "wb") as f:
        pickle.dump(_Payload(str(marker)), f)
    for name in ("evil.pkl", "evil2.pkl"):
        with pytest.raises(UnsafeCheckpointError, match=r"refers to (posix|os|nt)\.system.*nothing was run"):
            safe_load_vecnormalize(tmp_path / name, make_vec_env("CartPole-v1", n_envs=2))
    assert not marker.exists()
    # SB3's load runs it (the reason for this loader).
    with open(tmp_path / "evil2.pkl", "rb") as f:
        pickle.load(f)
    assert marker.exists()


class _EvilDtype:
    """np.dtype('V8') whose state declares an object field without the object flag: numpy would then read a pointer
    from the file's bytes (found in review: a read and an increment at an address the file chooses)."""

    def __reduce__(self):
        return (np.dtype, ("V8", False, True), (3, "|", None, ("a",), {"a": (np.dtype("O"), 0)}, 8, 1, 0))


class _EvilScalar:
    def __reduce__(self):
        from numpy._core.multiarray import scalar

        return (scalar, (_EvilDtype(), (0x4141414141414141).to_bytes(8, "little")))


class _FakeVecNormalize:
    def __reduce__(self):
        state = {"norm_obs_keys": None, "training": True, "norm_obs": True, "norm_reward": True, "clip_obs": _EvilScalar()}
        return (VecNormalize, (), state)


def test_a_crafted_dtype_never_reaches_numpy(tmp_path: Path) -> None:
    """Every numpy name resolves to a record; arrays are built here, for plain numeric dtypes only."""
    (tmp_path / "dtype.pkl").write_bytes(pickle.dumps(_FakeVecNormalize(), protocol=4))
    with pytest.raises(CheckpointError, match=r"dtype 'V8' is not a plain numeric dtype"):
        safe_load_vecnormalize(tmp_path / "dtype.pkl", make_vec_env("CartPole-v1", n_envs=1))


class _HugeEmptyArray:
    """An array record whose shape's product wraps to 0 in int64 while its data is empty."""

    def __reduce__(self):
        from numpy._core.multiarray import _reconstruct

        return (_reconstruct, (np.ndarray, (0,), b"b"), (1, (2**32, 2**32), np.dtype("f8"), False, b""))


def test_an_array_whose_size_does_not_match_its_data_is_named(tmp_path: Path) -> None:
    saved = _stepped("CartPole-v1")
    saved.obs_rms.mean = _HugeEmptyArray()  # type: ignore[assignment]
    (tmp_path / "huge.pkl").write_bytes(pickle.dumps(saved, protocol=4))
    with pytest.raises(CheckpointError, match=r"an array of shape \(4294967296, 4294967296\) and dtype float64 needs"):
        safe_load_vecnormalize(tmp_path / "huge.pkl", make_vec_env("CartPole-v1", n_envs=1))


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_every_pickle_protocol_of_sb3s_file_loads(tmp_path: Path, protocol: int) -> None:
    saved = _stepped("CartPole-v1")
    (tmp_path / "v.pkl").write_bytes(pickle.dumps(saved, protocol=protocol))
    _assert_same(safe_load_vecnormalize(tmp_path / "v.pkl", make_vec_env("CartPole-v1", n_envs=2)), saved)


def test_names_that_bypass_or_trick_the_lookup_are_refused(tmp_path: Path) -> None:
    import copyreg

    # EXT opcodes read copyreg's extension registry, not find_class: refused by opcode.
    module = os.system.__module__  # posix (or nt)
    copyreg.add_extension(module, "system", 0xBEEF)
    try:
        (tmp_path / "ext.pkl").write_bytes(pickle.dumps(os.system, protocol=2))
    finally:
        copyreg.remove_extension(module, "system", 0xBEEF)
    with pytest.raises(UnsafeCheckpointError, match="uses the pickle opcode EXT2"):
        safe_load_vecnormalize(tmp_path / "ext.pkl", make_vec_env("CartPole-v1", n_envs=1))
    # A dotted name is not walked (no getattr, no module __getattr__), a module not imported is not imported.
    for module, name in (("os", "path.__class__"), ("numpy", "f2py.Foo"), ("not_imported_module_xyz", "Thing")):
        (tmp_path / "name.pkl").write_bytes(f"c{module}\n{name}\n.".encode())
        with pytest.raises(UnsafeCheckpointError, match=f"refers to {module}.{name}"):
            safe_load_vecnormalize(tmp_path / "name.pkl", make_vec_env("CartPole-v1", n_envs=1))


def test_another_envs_statistics_are_named(tmp_path: Path) -> None:
    _stepped("CartPole-v1").save(tmp_path / "cartpole.pkl")
    with pytest.raises(CheckpointError, match=r"obs_rms.mean has shape \(4,\), the env's observations need \(3,\)"):
        safe_load_vecnormalize(tmp_path / "cartpole.pkl", make_vec_env("Pendulum-v1", n_envs=2))


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "not a readable VecNormalize file"),
        (pickle.dumps({"a": 1})[:-3], "not a readable VecNormalize file"),
        (pickle.dumps([1, 2]), "the file's object is not a recorded VecNormalize"),
    ],
)
def test_a_broken_file_is_a_clear_error(tmp_path: Path, content: bytes, message: str) -> None:
    (tmp_path / "bad.pkl").write_bytes(content)
    with pytest.raises(CheckpointError, match=message):
        safe_load_vecnormalize(tmp_path / "bad.pkl", make_vec_env("CartPole-v1", n_envs=1))
    with pytest.raises(CheckpointError, match="cannot read VecNormalize statistics"):
        safe_load_vecnormalize(tmp_path / "missing.pkl", make_vec_env("CartPole-v1", n_envs=1))


def test_bad_recorded_values_are_named(tmp_path: Path) -> None:
    saved = _stepped("CartPole-v1")
    saved.obs_rms.var[0] = -1.0
    saved.save(tmp_path / "negative.pkl")
    with pytest.raises(CheckpointError, match=r"obs_rms.var holds non-finite or negative values"):
        safe_load_vecnormalize(tmp_path / "negative.pkl", make_vec_env("CartPole-v1", n_envs=1))
    saved.obs_rms.var[0] = 1.0
    saved.gamma = "0.99"  # type: ignore[assignment]
    saved.save(tmp_path / "gamma.pkl")
    with pytest.raises(CheckpointError, match=r"gamma must be a finite number, got '0.99'"):
        safe_load_vecnormalize(tmp_path / "gamma.pkl", make_vec_env("CartPole-v1", n_envs=1))
