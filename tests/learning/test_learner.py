"""Learner: separates two feature clusters, objectives, threading (real thread, bounded waits)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
import torch

from wvn.config import WVNConfig, load_config_dict
from wvn.errors import ConfigError, InputError
from wvn.learning.learner import Batch, Learner
from wvn.learning.model import NetWeights, net_forward

E = 16
_centres = np.random.default_rng(7).normal(size=(2, E)).astype(np.float32)
TRAV, OTHER = _centres[0], _centres[0] + 2.0 * _centres[1]


def cluster(centre: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return (centre + 0.3 * rng.normal(size=(n, E))).astype(np.float32)


def two_clusters(n_nodes: int, rng: np.random.Generator) -> Batch:
    """Per node: 30 segments of the traversed cluster (20 supervised at 0.9), 70 of the far one."""
    feats = np.concatenate(
        [np.concatenate([cluster(TRAV, 30, rng), cluster(OTHER, 70, rng)]) for _ in range(n_nodes)]
    )
    labels = np.tile(np.r_[np.full(20, 0.9), np.zeros(80)], n_nodes).astype(np.float32)
    return Batch(feats, labels)


def cfg_with(**learning: object) -> WVNConfig:
    return load_config_dict({"learning": dict(learning)})


def wait_until(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.002)
    return cond()


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread() -> Iterator[None]:
    """Steps run in this thread: one intra-op thread, as the learner's own thread uses (2 OpenMP
    threads on 2 shared cores are many times slower)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def trained(one_torch_thread: None) -> Learner:
    # no dropout: the toy clusters are learned in 200 steps (dropout is tested on its own)
    learner = Learner(cfg_with(dropout=0.0), E, two_clusters)
    for _ in range(200):
        assert learner.step() is not None
    return learner


def test_separates_the_traversed_cluster_from_the_far_one(trained: Learner) -> None:
    rng = np.random.default_rng(123)
    near = trained.predict(cluster(TRAV, 200, rng))
    far = trained.predict(cluster(OTHER, 200, rng))
    assert near.traversability.mean() > 0.75 and far.traversability.mean() < 0.1
    assert near.confidence.mean() > 0.8 and far.confidence.mean() < 0.05
    assert near.traversable.float().mean() > 0.95
    # the adaptive threshold lets through about the FPR budget (0.15) of the unconfident segments
    assert far.traversable.float().mean() < 0.3
    assert trained.steps == 200 and len(trained.history) == 200
    assert trained.history[-1] < trained.history[0]


def test_adaptive_threshold_is_read_at_the_fpr(one_torch_thread: None) -> None:
    paper = Learner(cfg_with(threshold="adaptive", threshold_momentum=0.0), E, two_clusters)
    for _ in range(200):
        paper.step()
    batch = two_clusters(8, np.random.default_rng(5))
    pred = paper.predict(batch.features)
    neg = pred.traversability[(torch.as_tensor(batch.labels) == 0) & (pred.confidence < 0.5)]
    fpr = (neg >= paper.threshold).float().mean().item()
    assert paper.threshold != 0.5 and 0.05 < fpr < 0.3


def test_lower_threshold_rule_runs_in_the_learner(one_torch_thread: None) -> None:
    lower = Learner(
        cfg_with(threshold="lower", threshold_momentum=0.0, dropout=0.0), E, two_clusters
    )
    for _ in range(100):
        lower.step()
    batch = two_clusters(8, np.random.default_rng(5))
    pred = lower.predict(batch.features)
    labels = torch.as_tensor(batch.labels)
    assert lower.threshold != 0.5
    assert float(pred.traversable[labels != 0].float().mean()) > 0.9


def test_midpoint_threshold_sits_halfway_in_log_odds(trained: Learner) -> None:
    batch = two_clusters(8, np.random.default_rng(5))
    pred = trained.predict(batch.features)
    z = torch.logit(pred.traversability.double().clamp(1e-6, 1 - 1e-6))
    supervised = torch.as_tensor(batch.labels) != 0
    mid = 0.5 * (z[supervised].median() + z[~supervised].median())
    # a blend of recent batches' midpoints: near this batch's, far from either class
    assert abs(float(torch.logit(torch.tensor(trained.threshold))) - float(mid)) < 1.0
    assert z[~supervised].median() + 1.0 < mid < z[supervised].median() - 1.0


def test_threshold_momentum_blends_in_log_odds(one_torch_thread: None) -> None:
    fast = Learner(cfg_with(threshold_momentum=0.0), E, two_clusters)
    slow = Learner(cfg_with(threshold_momentum=0.95), E, two_clusters)
    seen_fast, seen_slow = [], []
    for _ in range(100):
        fast.step()
        slow.step()
        seen_fast.append(fast.threshold)
        seen_slow.append(slow.threshold)
    # same weights (same seed), so the first update is the same; then the slow one lags
    assert seen_fast[9] == pytest.approx(seen_slow[9])
    assert np.std(np.diff(seen_slow[10:])) < np.std(np.diff(seen_fast[10:]))


def test_same_seed_same_run_and_reset_reproduces_it() -> None:
    a = Learner(cfg_with(), E, two_clusters)
    b = Learner(cfg_with(), E, two_clusters)
    for _ in range(5):
        a.step()
        b.step()
    assert a.history == b.history
    a.reset()
    assert a.steps == 0 and a.history == [] and a.threshold == 0.5
    for _ in range(5):
        a.step()
    assert a.history == b.history


def test_weight_average_is_what_inference_uses() -> None:
    plain = Learner(cfg_with(), E, two_clusters)
    averaged = Learner(cfg_with(ema=0.8), E, two_clusters)
    avg = plain.model.snapshot()
    for _ in range(6):
        plain.step()
        averaged.step()
        w = plain.model.weights()
        avg = NetWeights(
            hidden=tuple(
                (0.8 * a + 0.2 * x.detach(), 0.8 * b + 0.2 * y.detach())
                for (a, b), (x, y) in zip(avg.hidden, w.hidden, strict=True)
            ),
            reco=(
                0.8 * avg.reco[0] + 0.2 * w.reco[0].detach(),
                0.8 * avg.reco[1] + 0.2 * w.reco[1],
            ),
            trav=(
                0.8 * avg.trav[0] + 0.2 * w.trav[0].detach(),
                0.8 * avg.trav[1] + 0.2 * w.trav[1],
            ),
        )
    assert plain.history == averaged.history  # training itself is unchanged
    x = torch.as_tensor(two_clusters(1, np.random.default_rng(9)).features)
    expected = net_forward(x, avg)[0].detach()
    got = averaged.predict(x).traversability
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=0)
    assert not torch.allclose(got, plain.predict(x).traversability, atol=1e-4)
    # the average survives a checkpoint round trip; a learner without it loads it too
    restored = Learner(cfg_with(ema=0.8), E, two_clusters)
    restored.load_state_dict(averaged.state_dict())
    torch.testing.assert_close(restored.predict(x).traversability, got, atol=0, rtol=0)
    Learner(cfg_with(), E, two_clusters).load_state_dict(averaged.state_dict())


def test_threshold_updates_every_n_steps() -> None:
    learner = Learner(cfg_with(threshold_update_every=4), E, two_clusters)
    thresholds = [learner.step().threshold for _ in range(8)]  # type: ignore[union-attr]
    assert thresholds[:3] == [0.5] * 3 and thresholds[3] != 0.5
    assert thresholds[4:7] == [thresholds[3]] * 3


def test_trav_objective_regresses_everything_unsupervised_to_zero() -> None:
    learner = Learner(cfg_with(objective="trav"), E, two_clusters)
    for _ in range(150):
        result = learner.step()
    assert result is not None and result.mu is None and result.threshold == 0.5
    near = learner.predict(cluster(TRAV, 200, np.random.default_rng(0)))
    # 20 of the 30 traversed segments per node are supervised at 0.9: the optimum is 0.6
    assert 0.5 < near.traversability.mean() < 0.7
    assert bool((near.confidence == 1).all()) and near.threshold == 0.5


def test_anomaly_objective_masks_by_confidence() -> None:
    learner = Learner(cfg_with(objective="anomaly"), E, two_clusters)
    trav_head = learner.model.trav_head.weight.detach().clone()
    for _ in range(150):
        learner.step()
    assert torch.equal(learner.model.trav_head.weight, trav_head)  # w_trav = 0
    rng = np.random.default_rng(0)
    near, far = learner.predict(cluster(TRAV, 100, rng)), learner.predict(cluster(OTHER, 100, rng))
    assert torch.equal(near.traversable, near.confidence > 0.5)
    assert torch.equal(near.traversability, near.confidence)
    assert near.traversable.float().mean() > 0.9 and far.traversable.float().mean() < 0.05


def test_fixed_threshold() -> None:
    learner = Learner(cfg_with(threshold="fixed", fixed_threshold=0.3), E, two_clusters)
    for _ in range(12):
        learner.step()
    assert learner.threshold == 0.3


@pytest.mark.parametrize("rule", ["lower", "adaptive", "midpoint"])
def test_the_threshold_rule_never_changes_the_weights(rule: str) -> None:
    """A fixed threshold and an adaptive rule train the same weights (the threshold is read off,
    never fed back into the loss), so the fixed rule's decisions are the adaptive learner's at
    that threshold (what the objective study reads Tab. III's fixed column off)."""
    fixed = Learner(cfg_with(threshold="fixed", fixed_threshold=0.5), E, two_clusters)
    adaptive = Learner(cfg_with(threshold=rule), E, two_clusters)
    for _ in range(60):
        fixed.step()
        adaptive.step()
    assert adaptive.threshold != 0.5
    x = two_clusters(3, np.random.default_rng(7)).features
    a, f = adaptive.predict(x, threshold=0.5), fixed.predict(x)
    assert torch.equal(a.traversability, f.traversability)
    assert torch.equal(a.traversable, f.traversable) and a.threshold == f.threshold == 0.5
    assert not torch.equal(adaptive.predict(x).traversable, a.traversable)


def test_a_shadow_rule_reads_the_threshold_its_own_training_would() -> None:
    lower = Learner(cfg_with(threshold="lower"), E, two_clusters, shadow_rules=("adaptive",))
    roc = Learner(cfg_with(threshold="adaptive"), E, two_clusters)
    assert lower.shadow_thresholds == {"adaptive": lower.threshold}  # before any update
    for _ in range(60):
        lower.step()
        roc.step()
    assert lower.shadow_thresholds["adaptive"] == roc.threshold != lower.threshold
    lower.reset()
    assert lower.shadow_thresholds == {"adaptive": lower.threshold}
    with pytest.raises(ConfigError, match="shadow_rules"):
        Learner(cfg_with(), E, two_clusters, shadow_rules=("fixed",))


def test_no_batch_or_no_supervision_makes_no_step() -> None:
    empty = Learner(cfg_with(), E, lambda n, rng: None)
    assert empty.step() is None and empty.steps == 0
    unlabelled = Learner(
        cfg_with(), E, lambda n, rng: Batch(np.zeros((3, E), np.float32), np.zeros(3, np.float32))
    )
    assert unlabelled.step() is None and unlabelled.steps == 0


def test_malformed_batches_are_rejected() -> None:
    bad_dim = Learner(cfg_with(), E, lambda n, rng: Batch(np.zeros((3, E + 1)), np.ones(3)))
    with pytest.raises(InputError, match=rf"shape \(N, {E}\), got \(3, {E + 1}\)"):
        bad_dim.step()
    bad_labels = Learner(cfg_with(), E, lambda n, rng: Batch(np.zeros((3, E)), np.ones(2)))
    with pytest.raises(InputError, match=r"labels must have shape \(3,\), got \(2,\)"):
        bad_labels.step()
    nan = np.zeros((3, E))
    nan[1, 2] = np.nan
    with pytest.raises(InputError, match="finite"):
        Learner(cfg_with(), E, lambda n, rng: Batch(nan, np.ones(3))).step()
    with pytest.raises(InputError, match=rf"\(N, {E}\), got \(2, 3\)"):
        bad_dim.predict(np.zeros((2, 3), np.float32))


def test_batch_source_gets_batch_size_and_the_seeded_rng() -> None:
    seen: list[tuple[int, float]] = []

    def source(n: int, rng: np.random.Generator) -> Batch:
        seen.append((n, float(rng.random())))
        return two_clusters(n, rng)

    Learner(cfg_with(batch_size=3, seed=11), E, source).step()
    assert seen == [(3, float(np.random.default_rng(11).random()))]


def test_predict_does_not_wait_for_a_running_step() -> None:
    learner = Learner(cfg_with(), E, two_clusters)
    learner.step()
    out: list[object] = []
    with learner._step_lock:  # a step in progress holds this lock for its whole duration
        t = threading.Thread(
            target=lambda: out.append(learner.predict(np.zeros((4, E), np.float32)))
        )
        t.start()
        t.join(timeout=2.0)
    assert not t.is_alive() and len(out) == 1


def test_predict_while_the_thread_trains() -> None:
    learner = Learner(cfg_with(), E, two_clusters)
    x = cluster(TRAV, 100, np.random.default_rng(3))
    learner.start()
    try:
        assert wait_until(lambda: learner.steps >= 3)
        seen_steps = set()
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            pred = learner.predict(x)
            assert pred.traversability.shape == (100,) and bool(
                torch.isfinite(pred.confidence).all()
            )
            assert bool(((pred.traversability >= 0) & (pred.traversability <= 1)).all())
            seen_steps.add(pred.step)
        assert len(seen_steps) > 1  # the weights were refreshed while predicting
    finally:
        assert learner.stop(timeout=2.0)
    assert not learner.running and learner.error is None


def test_pause_resume_reset_stop_are_prompt() -> None:
    learner = Learner(cfg_with(), E, two_clusters)
    learner.start()
    try:
        assert wait_until(lambda: learner.steps >= 3)
        learner.pause()
        frozen = learner.steps
        time.sleep(0.05)
        assert learner.steps == frozen and learner.paused and learner.running
        learner.reset()
        assert learner.steps == 0
        time.sleep(0.02)
        assert learner.steps == 0  # still paused after the reset
        learner.resume()
        assert wait_until(lambda: learner.steps >= 2)
        t0 = time.monotonic()
    finally:
        assert learner.stop(timeout=2.0)
    assert time.monotonic() - t0 < 1.0 and not learner.running
    stopped_at = learner.steps
    time.sleep(0.02)
    assert learner.steps == stopped_at
    learner.start()  # restartable
    assert wait_until(lambda: learner.steps > stopped_at)
    assert learner.stop(timeout=2.0)


def test_idle_thread_waits_for_data_and_stops_promptly() -> None:
    ready = threading.Event()
    learner = Learner(
        cfg_with(idle_wait_s=0.01),
        E,
        lambda n, rng: two_clusters(n, rng) if ready.is_set() else None,
    )
    learner.start()
    time.sleep(0.05)
    assert learner.steps == 0
    ready.set()
    assert wait_until(lambda: learner.steps >= 1)
    assert learner.stop(timeout=2.0)


def test_a_failing_source_ends_the_thread_and_keeps_the_cause() -> None:
    calls = []

    def source(n: int, rng: np.random.Generator) -> Batch:
        calls.append(n)
        if len(calls) > 2:
            raise OSError("mission store went away")
        return two_clusters(n, rng)

    learner = Learner(cfg_with(), E, source)
    learner.start()
    assert wait_until(lambda: not learner.running)
    assert isinstance(learner.error, OSError) and "went away" in str(learner.error)
    assert learner.steps == 2
    learner.stop()


def test_throttle_limits_the_step_rate() -> None:
    learner = Learner(cfg_with(max_steps_per_second=50.0), E, two_clusters)
    learner.start()
    time.sleep(0.2)
    assert learner.stop(timeout=2.0)
    assert 1 <= learner.steps <= 12


def test_dropout_and_weight_decay_still_learn_the_traversed_cluster(
    one_torch_thread: None,
) -> None:
    learner = Learner(cfg_with(dropout=0.2, weight_decay=0.01), E, two_clusters)
    assert isinstance(learner.optimizer, torch.optim.AdamW)
    for _ in range(300):
        learner.step()
    rng = np.random.default_rng(7)
    near = learner.predict(cluster(TRAV, 200, rng))
    far = learner.predict(cluster(OTHER, 200, rng))
    assert near.traversable.float().mean() > 0.9 and far.traversable.float().mean() < 0.3
    # the confidence statistics are those of clean reconstructions: near segments are confident
    assert near.confidence.mean() > 0.7


def with_rare_slowed(n_nodes: int, rng: np.random.Generator) -> Batch:
    """:func:`two_clusters` plus, per node, 2 segments of a third cluster (mud) supervised at 0.1
    (the robot was slowed there) and 8 unsupervised ones of it."""
    base = two_clusters(n_nodes, rng)
    mud = [cluster(MUD, 10, rng) for _ in range(n_nodes)]
    labels = np.tile(np.r_[np.full(2, 0.1), np.zeros(8)], n_nodes).astype(np.float32)
    return Batch(
        np.concatenate([np.asarray(base.features), *mud]),
        np.concatenate([np.asarray(base.labels), labels]),
    )


MUD = TRAV + 1.0 * _centres[1]


@pytest.mark.parametrize("weight", [1.0, 20.0])
def test_slowed_options_keep_slowed_ground_novel_and_low(weight: float) -> None:
    rng = np.random.default_rng(3)
    paper = cfg_with(dropout=0.0, reconstruct_slowed=True, slowed_weight=1.0)
    plain = Learner(paper, E, with_rare_slowed)
    novel = Learner(
        cfg_with(dropout=0.0, reconstruct_slowed=False, slowed_weight=weight), E, with_rare_slowed
    )
    for _ in range(200):
        plain.step()
        novel.step()
    mud = cluster(MUD, 200, rng)
    # reconstructed like the path, mud is familiar; left out, it stays novel
    assert plain.predict(mud).confidence.mean() > novel.predict(mud).confidence.mean() + 0.2
    assert float(novel.predict(mud).traversability.mean()) < 0.3
    near = novel.predict(cluster(TRAV, 200, rng))
    assert near.traversable.float().mean() > 0.9


def test_slowed_options_are_checked() -> None:
    with pytest.raises(ConfigError, match="slowed_label"):
        cfg_with(slowed_label=0.0)
    with pytest.raises(ConfigError, match="slowed_weight"):
        cfg_with(slowed_weight=-1.0)


def _with_held_out(batch: Batch, held_out: np.ndarray) -> Batch:
    return Batch(batch.features, batch.labels, held_out=held_out)


def test_held_out_segments_never_train_and_set_the_threshold() -> None:
    """``calibration_fraction``: what the held-out segments contain changes the threshold only,
    never the weights; the threshold is the rule read off them under the inference weights."""
    n = 100 * 8
    held_out = np.zeros(n, dtype=bool)
    held_out[::5] = True

    def source(scramble: bool) -> Callable[[int, np.random.Generator], Batch]:
        def draw(k: int, rng: np.random.Generator) -> Batch:
            batch = two_clusters(k, rng)
            feats = np.array(batch.features)
            if scramble:  # what is held out is replaced by noise of another scale
                feats[held_out] = 5.0 * np.random.default_rng(1).normal(size=(held_out.sum(), E))
            return _with_held_out(Batch(feats, batch.labels), held_out)

        return draw

    cfg = cfg_with(dropout=0.0, calibration_fraction=0.2, threshold_momentum=0.0)
    plain, scrambled = Learner(cfg, E, source(False)), Learner(cfg, E, source(True))
    for _ in range(30):
        plain.step()
        scrambled.step()
    for a, b in zip(plain.model.parameters(), scrambled.model.parameters(), strict=True):
        assert torch.equal(a, b)
    assert plain.threshold != pytest.approx(scrambled.threshold, abs=1e-3)
    # the last update (step 30) read the midpoint off step 30's held-out segments
    batch = source(False)(8, _replayed_rng(plain, 30))
    h = torch.as_tensor(held_out)
    pred = plain.predict(torch.as_tensor(batch.features)[h])
    z = torch.logit(pred.traversability.double().clamp(1e-6, 1 - 1e-6)).numpy()
    positive = np.asarray(batch.labels)[held_out] != 0
    mid = 1.0 / (1.0 + np.exp(-0.5 * (np.median(z[positive]) + np.median(z[~positive]))))
    assert plain.threshold == pytest.approx(float(mid), rel=1e-5)


def _replayed_rng(learner: Learner, step: int) -> np.random.Generator:
    """The batch rng as it was before step ``step`` (the learner draws one batch per step)."""
    rng = np.random.default_rng(learner.cfg.learning.seed)
    for _ in range(step - 1):
        two_clusters(learner.cfg.learning.batch_size, rng)
    return rng


def test_held_out_mask_is_checked() -> None:
    def bad(k: int, rng: np.random.Generator) -> Batch:
        return _with_held_out(two_clusters(k, rng), np.zeros(3, dtype=bool))

    with pytest.raises(InputError, match="held_out"):
        Learner(cfg_with(), E, bad).step()


def test_ignored_segments_are_not_pulled_down_and_the_mask_is_checked() -> None:
    """``Batch.ignored`` (far ground): the unsupervised segments it marks are not regressed to 0,
    so after the same steps they score higher than when they count as negatives."""

    def source(ignore: bool) -> Callable[[int, np.random.Generator], Batch]:
        def draw(k: int, rng: np.random.Generator) -> Batch:
            b = two_clusters(k, rng)
            ignored = np.tile(np.r_[np.zeros(30, bool), np.ones(70, bool)], k)  # the far cluster
            return Batch(b.features, b.labels, ignored=ignored if ignore else None)

        return draw

    scores = []
    for ignore in (False, True):
        learner = Learner(cfg_with(dropout=0.0), E, source(ignore))
        for _ in range(150):
            learner.step()
        far = cluster(OTHER, 200, np.random.default_rng(9))
        scores.append(float(learner.predict(torch.as_tensor(far)).traversability.mean()))
    assert scores[1] > scores[0] + 0.05

    def bad(k: int, rng: np.random.Generator) -> Batch:
        b = two_clusters(k, rng)
        return Batch(b.features, b.labels, ignored=np.zeros(3, dtype=bool))

    with pytest.raises(InputError, match=r"Batch\.ignored"):
        Learner(cfg_with(), E, bad).step()


def test_confidence_gate_makes_the_novel_untraversable_and_keeps_the_rest(
    trained: Learner,
) -> None:
    gated = Learner(cfg_with(dropout=0.0, confidence_gate=0.5), E, two_clusters)
    gated.load_state_dict(trained.state_dict())
    rng = np.random.default_rng(7)
    # between the clusters: some confident, some novel, some of the novel scored high
    x = np.concatenate([cluster(TRAV, 100, rng), cluster(0.5 * (TRAV + OTHER), 300, rng)])
    plain, out = trained.predict(x), gated.predict(x)
    novel = plain.confidence < 0.5
    assert 0 < int(novel.sum()) < len(x)
    assert torch.equal(out.confidence, plain.confidence)
    assert not bool(out.traversable[novel].any())
    assert bool((out.traversability[novel] < out.threshold).all())
    kept = ~novel
    assert torch.equal(out.traversability[kept], plain.traversability[kept])
    assert torch.equal(out.traversable[kept], plain.traversable[kept])
    assert bool(out.traversable[kept].any())
    with pytest.raises(ConfigError, match="confidence_gate"):
        cfg_with(confidence_gate=1.5)
