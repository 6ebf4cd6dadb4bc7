"""Checkpoints: exact round trip, atomic writes, truncated/foreign/mismatched files."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from wvn.config import load_config_dict
from wvn.errors import CheckpointError, InputError
from wvn.learning.checkpoint import load_checkpoint, save_checkpoint
from wvn.learning.learner import Batch, Learner

E = 10


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def source(n_nodes: int, rng: np.random.Generator) -> Batch:
    feats = rng.normal(size=(n_nodes * 20, E)).astype(np.float32)
    labels = np.where(feats[:, 0] > 0.5, 0.8, 0.0).astype(np.float32)
    return Batch(feats, labels)


def trained(steps: int = 25, **learning: object) -> Learner:
    cfg = load_config_dict({"learning": {"threshold_update_every": 5, **learning}})
    learner = Learner(cfg, E, source)
    for _ in range(steps):
        learner.step()
    return learner


def test_save_then_load_predicts_identically(tmp_path: Path) -> None:
    a = trained()
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, a, {"mission": "park", "nodes": [1, 2]})
    b = Learner(a.cfg, E, source)
    payload = load_checkpoint(path, b)
    assert payload["extra"] == {"mission": "park", "nodes": [1, 2]}
    x = torch.randn(50, E)
    pa, pb = a.predict(x), b.predict(x)
    assert torch.equal(pa.traversability, pb.traversability)
    assert torch.equal(pa.confidence, pb.confidence)
    assert torch.equal(pa.traversable, pb.traversable)
    assert a.threshold == b.threshold != 0.5
    assert a.steps == b.steps == 25 and a.history == b.history
    assert a.confidence.stats == b.confidence.stats and a.confidence.stats is not None


def test_resumed_training_continues_exactly(tmp_path: Path) -> None:
    a = trained(10)
    save_checkpoint(tmp_path / "c.pt", a)
    b = Learner(a.cfg, E, source)
    load_checkpoint(tmp_path / "c.pt", b)
    for _ in range(5):
        a.step()
        b.step()
    assert a.history == b.history  # optimiser moments and sampling state were restored


def test_feature_dim_mismatch_names_both_numbers(tmp_path: Path) -> None:
    save_checkpoint(tmp_path / "c.pt", trained(2))
    other = Learner(load_config_dict({}), E + 3, source)
    with pytest.raises(CheckpointError, match=rf"c\.pt.*feature_dim={E}.*feature_dim={E + 3}"):
        load_checkpoint(tmp_path / "c.pt", other)
    small = Learner(load_config_dict({"learning": {"hidden": [8]}}), E, source)
    with pytest.raises(CheckpointError, match=r"hidden=\(256, 8\).*hidden=\(8,\)"):
        load_checkpoint(tmp_path / "c.pt", small)


def test_truncated_file_is_a_checkpoint_error(tmp_path: Path) -> None:
    path = tmp_path / "c.pt"
    save_checkpoint(path, trained(2))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"cannot read checkpoint .*c\.pt \(truncated"):
        load_checkpoint(path)


def test_foreign_files_are_checkpoint_errors(tmp_path: Path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint")
    with pytest.raises(CheckpointError, match=r"notes\.txt"):
        load_checkpoint(text)
    other = tmp_path / "model.pt"
    torch.save({"weight": torch.zeros(2)}, other)
    with pytest.raises(CheckpointError, match=r"model\.pt is not a wvn learner checkpoint"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError, match=r"checkpoint not found: .*missing\.pt"):
        load_checkpoint(tmp_path / "missing.pt")


def test_load_uses_weights_only(tmp_path: Path) -> None:
    class Evil:
        def __reduce__(self) -> tuple[object, tuple[str]]:
            return (os.system, ("echo pwned",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "wvn.learner", "x": Evil()}, path)
    with pytest.raises(CheckpointError, match=r"evil\.pt"):
        load_checkpoint(path)


def test_write_is_atomic(tmp_path: Path) -> None:
    path = tmp_path / "c.pt"
    learner = trained(2)
    save_checkpoint(path, learner, {"v": 1})
    before = path.read_bytes()
    with pytest.raises(InputError, match=r"ndarray at extra\.bad"):
        save_checkpoint(path, learner, {"bad": np.zeros(2)})
    assert path.read_bytes() == before
    save_checkpoint(path, learner, {"v": 2})
    assert load_checkpoint(path)["extra"] == {"v": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]  # no temporary file left


def test_save_while_the_thread_trains(tmp_path: Path) -> None:
    learner = trained(2)
    learner.start()
    try:
        for i in range(3):
            save_checkpoint(tmp_path / f"c{i}.pt", learner)
    finally:
        assert learner.stop(timeout=2.0)
    for i in range(3):
        state = load_checkpoint(tmp_path / f"c{i}.pt")["learner"]
        assert len(state["history"]) == state["steps"]  # a consistent state, not a torn one


def test_a_crash_during_the_write_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "c.pt"
    learner = trained(2)
    save_checkpoint(path, learner)
    before = path.read_bytes()

    def crash(obj: object, f: object) -> None:  # fault injection: half a file, then the failure
        f.write(before[:100])  # type: ignore[attr-defined]
        raise OSError("No space left on device")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(CheckpointError, match=r"cannot write checkpoint .*c\.pt: No space left"):
        save_checkpoint(path, learner)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]
