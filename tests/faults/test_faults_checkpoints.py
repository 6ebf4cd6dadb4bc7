"""Faulty checkpoints given to WVNPipeline.load / from_checkpoint and load_checkpoint.

Each case asserts the CheckpointError's message, that a pipeline which tried to load the file
kept its model (it equals a twin and learns on like it), and for hostile pickles that the code
inside never ran (a sentinel file it would create does not exist).
"""

from __future__ import annotations

import builtins
import hashlib
import io
import json
import pickle
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from fault_world import PROBE, assert_unharmed, config, trained

from wvn import WVNPipeline
from wvn.errors import CheckpointError, WVNError
from wvn.learning.checkpoint import CHECKPOINT_MAGIC, encode_checkpoint, load_checkpoint

pytestmark = pytest.mark.faults


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """The bytes of a good checkpoint of a differently trained pipeline (more samples)."""
    path = tmp_path_factory.mktemp("ckpt") / "good.pt"
    trained(n=100).save(path)
    return path.read_bytes()


def payload_of(data: bytes) -> dict:
    end = data.index(b"\n", len(CHECKPOINT_MAGIC))
    return torch.load(io.BytesIO(data[end + 1 :]), weights_only=True)


def with_nan_weight(data: bytes) -> bytes:
    payload = payload_of(data)
    weight = next(k for k in payload["learner"]["model"] if k.endswith("weight"))
    payload["learner"]["model"][weight][0, 0] = float("nan")
    return encode_checkpoint(payload)  # a correct hash: only the finite check can catch it


def with_inf_threshold(data: bytes) -> bytes:
    payload = payload_of(data)
    payload["learner"]["threshold"] = float("inf")
    return encode_checkpoint(payload)


def bit_flipped(data: bytes) -> bytes:
    out = bytearray(data)
    out[len(out) - 2000] ^= 0x10  # inside the tensor data of the payload
    return bytes(out)


def legacy_v1(data: bytes) -> bytes:
    payload = payload_of(data)
    payload["version"] = 1
    buf = io.BytesIO()
    torch.save(payload, buf)
    return buf.getvalue()


def legacy_v1_flipped(data: bytes) -> bytes:
    raw = bytearray(legacy_v1(data))
    with zipfile.ZipFile(io.BytesIO(bytes(raw))) as zf:
        info = max(zf.infolist(), key=lambda i: i.file_size)  # the largest tensor
    off = info.header_offset  # the local header's name and extra lengths give the data start
    start = off + 30 + int.from_bytes(raw[off + 26 : off + 28], "little")
    start += int.from_bytes(raw[off + 28 : off + 30], "little")
    raw[start + 5] ^= 0x01
    return bytes(raw)


def future_version(data: bytes) -> bytes:
    end = data.index(b"\n", len(CHECKPOINT_MAGIC))
    header = json.loads(data[len(CHECKPOINT_MAGIC) : end])
    header["version"] = 99
    return CHECKPOINT_MAGIC + json.dumps(header).encode() + data[end:]


def foreign_torch(_: bytes) -> bytes:
    buf = io.BytesIO()
    torch.save({"state_dict": {"fc.weight": torch.zeros(3, 3)}, "epoch": 4}, buf)
    return buf.getvalue()


def other_features(data: bytes) -> bytes:
    payload = payload_of(data)
    payload["extra"]["standardizer"]["sum"] = torch.zeros(7, dtype=torch.float64)
    return encode_checkpoint(payload)


def bad_saved_config(data: bytes) -> bytes:
    payload = payload_of(data)
    payload["extra"]["config"]["learning"]["lerning_rate"] = 1.0
    return encode_checkpoint(payload)


FAULTS: dict[str, tuple[Callable[[bytes], bytes], str]] = {
    "empty": (lambda d: b"", r"truncated: the file is empty"),
    "plain_text": (lambda d: b"threshold: 0.5\nweights: none\n", r"looks like text: 'threshold"),
    "random_bytes": (lambda d: bytes(range(256)) * 4, r"is not a wvn learner checkpoint"),
    "truncated_half": (lambda d: d[: len(d) // 2], r"truncated: the header promises \d+"),
    "truncated_magic": (lambda d: d[:5], r"truncated inside the magic"),
    "truncated_header": (lambda d: d[: len(CHECKPOINT_MAGIC) + 10], r"truncated or damaged header"),
    "trailing_bytes": (lambda d: d + b"junk", r"damaged: 4 bytes follow"),
    "bit_flip": (bit_flipped, r"damaged: content hash mismatch"),
    "nan_weights": (with_nan_weight, r"non-finite values in checkpoint\.learner\.model\..*1 NaN"),
    "inf_threshold": (with_inf_threshold, r"non-finite values in checkpoint\.learner\.threshold"),
    "legacy_bit_flip": (legacy_v1_flipped, r"damaged: CRC mismatch"),
    "future_version": (
        future_version,
        r"version 99; this wvn reads 'wvn\.learner' versions 1 and 2",
    ),
    "foreign_torch_file": (foreign_torch, r"not a wvn learner checkpoint: expected format"),
    "feature_mismatch": (other_features, r"feature statistics sum of shape \(7,\)"),
    "invalid_saved_config": (bad_saved_config, r"invalid configuration: .*learning\.lerning_rate"),
}


@pytest.mark.parametrize("kind", sorted(FAULTS))
def test_faulty_checkpoint_is_refused_and_the_model_kept(tmp_path, saved, kind: str) -> None:
    make, message = FAULTS[kind]
    path = tmp_path / "model.pt"
    path.write_bytes(make(saved))
    pipe = trained()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no torch warning reaches the user
        with pytest.raises(CheckpointError, match=message) as err:
            pipe.load(path)
        with pytest.raises(CheckpointError, match=message):
            WVNPipeline.from_checkpoint(path)
    assert "model.pt" in str(err.value)
    assert "weights_only" not in str(err.value)  # torch's "retry with weights_only=False" advice
    assert_unharmed(pipe)


def test_missing_checkpoint_and_folder(tmp_path) -> None:
    with pytest.raises(CheckpointError, match=r"checkpoint not found: .*absent\.pt"):
        WVNPipeline.from_checkpoint(tmp_path / "absent.pt")
    with pytest.raises(CheckpointError, match=r"is not a file"):
        load_checkpoint(tmp_path)


def test_shape_mismatch_keeps_the_model(tmp_path, saved) -> None:
    path = tmp_path / "model.pt"
    path.write_bytes(saved)
    pipe = trained(config(learning={"hidden": [32, 8]}))
    before = pipe.predict(PROBE)
    with pytest.raises(CheckpointError, match=r"hidden=\(64, 16\).*hidden=\(32, 8\)"):
        pipe.load(path)
    assert (before.traversability == pipe.predict(PROBE).traversability).all()
    assert pipe.learner.model.hidden_sizes == (32, 8)


def test_backbone_mismatch_is_refused(tmp_path, saved) -> None:
    path = tmp_path / "model.pt"
    path.write_bytes(saved)
    pipe = trained(config(backbone={"input_size": [64, 64]}))
    with pytest.raises(CheckpointError, match=r"written for backbone classical at \(48, 64\)"):
        pipe.load(path)


def test_legacy_version_1_file_still_loads(tmp_path, saved) -> None:
    good = tmp_path / "good.pt"
    good.write_bytes(saved)
    old = tmp_path / "old.pt"
    old.write_bytes(legacy_v1(saved))
    a, b = WVNPipeline.from_checkpoint(good), WVNPipeline.from_checkpoint(old)
    assert (a.predict(PROBE).traversability == b.predict(PROBE).traversability).all()


class _Hostile:
    """Unpickling this creates ``path``: proof that code from the file ran."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (builtins.exec, (f"open({str(self.path)!r}, 'w').close()",))


def _hostile_files(sentinel: Path) -> dict[str, bytes]:
    evil = {
        "format": "wvn.learner",
        "version": 2,
        "learner": {},
        "extra": {"x": _Hostile(sentinel)},
    }
    buf = io.BytesIO()
    torch.save({**evil, "version": 1}, buf)
    body = io.BytesIO()
    torch.save(evil, body)
    digest = hashlib.sha256(body.getvalue()).hexdigest()
    header = {"format": "wvn.learner", "version": 2, "payload_bytes": len(body.getvalue()),
              "payload_sha256": digest}  # fmt: skip
    return {
        "raw_pickle": pickle.dumps(evil),
        "torch_zip": buf.getvalue(),
        "hashed_envelope": CHECKPOINT_MAGIC + json.dumps(header).encode() + b"\n" + body.getvalue(),
    }


def test_the_hostile_pickle_would_run_code(tmp_path) -> None:
    """Control: the payload really is hostile (plain pickle runs it)."""
    sentinel = tmp_path / "ran"
    pickle.loads(_hostile_files(sentinel)["raw_pickle"])
    assert sentinel.exists()


@pytest.mark.parametrize("wrapping", ["raw_pickle", "torch_zip", "hashed_envelope"])
def test_hostile_pickle_is_refused_and_never_run(tmp_path, wrapping: str) -> None:
    sentinel = tmp_path / "ran"
    path = tmp_path / "evil.pt"
    path.write_bytes(_hostile_files(sentinel)[wrapping])
    pipe = trained()
    with pytest.raises(CheckpointError, match=r"evil\.pt") as err:
        pipe.load(path)
    assert not sentinel.exists()
    assert "weights_only" not in str(err.value)
    if wrapping != "raw_pickle":
        assert "refused checkpoint" in str(err.value) and "references exec" in str(err.value)
        assert "nothing in it was run" in str(err.value)
    assert isinstance(err.value, WVNError)
    assert_unharmed(pipe)


def test_a_diverged_learner_is_not_saved(tmp_path) -> None:
    pipe = trained()
    path = tmp_path / "model.pt"
    pipe.save(path)
    before = path.read_bytes()
    with torch.no_grad():
        next(pipe.learner.model.parameters()).fill_(float("nan"))
    with pytest.raises(CheckpointError, match=r"not writing checkpoint .*non-finite values"):
        pipe.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt"]
