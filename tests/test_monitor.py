"""FoMo-FD: ODE oracles, conformal thresholds, tiny models learning, scoring, OnlineMonitor."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import synthetic_episodes

from monitor.artifacts import MonitorCheckpointError, load_models, save_models
from monitor.calibration import conformal_threshold
from monitor.evaluation import auroc, rate_upper_bound
from monitor.normalise import Normalisation
from monitor.ode import integrate
from monitor.online import OnlineMonitor
from monitor.progress import ProgressModel, progress_features
from monitor.rnd import RNDConfig
from monitor.scoring import SCORERS, SolverConfig, Window, batch_scores, make_scorer
from monitor.statistics import alarm_series
from monitor.train import (
    MonitorData,
    MonitorTrainConfig,
    demo_latents,
    train_monitor,
    train_world_model,
    window_ends,
)
from monitor.vae import FeatureVAE, VAEConfig, utilisation_loss
from monitor.world_model import FlowWorldModel, WorldModelConfig

SHAPE = (4, 4, 2)
TINY_WM = WorldModelConfig(latent_shape=SHAPE, history=2, horizon=2, hidden=16, depth=1, heads=2)


@pytest.mark.parametrize(
    ("method", "steps", "tol"), [("euler", 400, 5e-3), ("midpoint", 100, 2e-4), ("rk4", 20, 1e-5)]
)
def test_inverse_transport_recovers_the_known_start_point(
    method: str, steps: int, tol: float
) -> None:
    # dx/dtau = a x has the flow x(tau) = x0 exp(a tau): from x1 at tau = 1 back to x0.
    a = torch.tensor([0.5, -1.0, 2.0])
    x0 = torch.tensor([[1.0, 2.0, -0.5]])
    x1 = x0 * torch.exp(a)
    recovered = integrate(lambda x, tau: a * x, x1, 1.0, 0.0, steps, method)
    torch.testing.assert_close(recovered, x0, atol=tol, rtol=tol)


def test_straight_paths_invert_exactly_in_one_euler_step() -> None:
    x0, x1 = torch.randn(3, 5), torch.randn(3, 5)
    field = lambda x, tau: x1 - x0  # noqa: E731  (the linear path's velocity)
    torch.testing.assert_close(integrate(field, x1, 1.0, 0.0, 1), x0)
    with pytest.raises(ValueError, match="valid: euler, midpoint, rk4"):
        integrate(field, x1, 1.0, 0.0, 1, "dopri")


def test_threshold_rank_formula_on_hand_made_lists() -> None:
    scores = [5.0, 1.0, 4.0, 2.0, 3.0]
    assert conformal_threshold(scores, 0.2) == 5.0  # ceil(6 * 0.8) = 5th smallest
    assert conformal_threshold(scores, 0.5) == 3.0  # ceil(6 * 0.5) = 3rd
    assert conformal_threshold(scores, 1 / 6) == 5.0  # the smallest alpha N = 5 allows
    assert conformal_threshold(list(range(19)), 0.05) == 18.0  # the paper's N = 19, alpha = 0.05
    with pytest.raises(ValueError, match="needs at least N = 9"):
        conformal_threshold(scores, 0.1)
    with pytest.raises(ValueError, match="needs at least N = 19"):
        conformal_threshold(list(range(10)), 0.05)
    with pytest.raises(ValueError):
        conformal_threshold(scores, 1.0)


def test_auroc_on_hand_made_peaks() -> None:
    assert auroc([1.0, 2.0, 3.0], [2.0, 4.0]) == 0.75  # (1 + tie/2 + 3) of 6 pairs
    assert auroc([1.0, 2.0], [3.0, 4.0]) == 1.0
    assert auroc([3.0, 4.0], [1.0, 2.0]) == 0.0
    with pytest.raises(ValueError, match="both kinds"):
        auroc([], [1.0])


def test_clopper_pearson_bound_in_its_closed_forms() -> None:
    # 0 of n: (1 - p)^n = 0.05; n - 1 of n: 1 - p^n = 0.05
    assert rate_upper_bound(0, 20) == pytest.approx(1 - 0.05 ** (1 / 20), abs=1e-12)
    assert rate_upper_bound(19, 20) == pytest.approx(0.95 ** (1 / 20), abs=1e-12)
    assert rate_upper_bound(0, 60, 0.99) == pytest.approx(1 - 0.01 ** (1 / 60), abs=1e-12)
    assert rate_upper_bound(5, 5) == 1.0
    assert rate_upper_bound(2, 60) > rate_upper_bound(1, 60) > 1 / 60
    with pytest.raises(ValueError, match="events <= trials"):
        rate_upper_bound(3, 2)


def test_false_alarm_rate_on_exchangeable_scores_is_at_most_alpha() -> None:
    rng = np.random.default_rng(0)
    alpha, n, trials = 0.1, 19, 5000
    calibration = rng.gamma(2.0, size=(trials, n))
    test = rng.gamma(2.0, size=trials)
    thresholds = np.array([conformal_threshold(row, alpha) for row in calibration])
    far = float((test > thresholds).mean())
    assert far <= alpha + 0.015
    assert far >= alpha - 0.05  # and not vacuous: 1 - 18/20 = 0.1 expected


def test_tiny_vae_reduces_its_loss_and_uses_its_channels() -> None:
    torch.manual_seed(0)
    features = torch.randn(64, 4, 4, 16) @ torch.randn(16, 16)
    vae = FeatureVAE(VAEConfig(feature_dim=16, latent_dim=4, hidden_dim=32))
    vae.set_feature_stats(features)
    optimizer = torch.optim.Adam(vae.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss, _ = vae.loss(features)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])
    assert float(utilisation_loss(torch.randn(100, 8))) < 0.05
    collapsed = torch.cat([torch.randn(100, 1) * 10, torch.randn(100, 7) * 0.01], dim=1)
    assert float(utilisation_loss(collapsed)) > 1.0


def test_tiny_world_model_reduces_its_loss() -> None:
    torch.manual_seed(0)
    model = FlowWorldModel(TINY_WM)
    history, actions = torch.randn(16, 2, *SHAPE), torch.randn(16, 2, 7)
    endpoint, nxt = history[:, -1] + 0.5, history[:, -1] + 0.25
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss, parts = model.loss("wrist", history, actions, endpoint, nxt)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert set(parts) == {"fm", "aux"}
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:5])


@pytest.mark.parametrize("mode", ["none", "mod", "tok", "tok+mod"])
def test_every_conditioning_mode_gives_a_velocity_of_the_latent_shape(mode: str) -> None:
    config = WorldModelConfig(**{**TINY_WM.__dict__, "conditioning": mode})
    velocity, aux = FlowWorldModel(config)(
        "fixed",
        torch.randn(3, *SHAPE),
        torch.rand(3),
        torch.randn(3, 2, *SHAPE),
        torch.randn(3, 2, 7),
    )
    assert velocity.shape == (3, *SHAPE) and aux is not None and aux.shape == (3, *SHAPE)
    with pytest.raises(ValueError, match="valid: none, mod, tok, tok"):
        WorldModelConfig(conditioning="film")


@pytest.fixture(scope="module")
def trained() -> tuple:
    data = synthetic_episodes()
    models, curves = train_monitor(
        data,
        encoder="test-encoder@000",
        vae_config=VAEConfig(feature_dim=16, latent_dim=2, hidden_dim=32),
        wm_config=TINY_WM,
        rnd_config=RNDConfig(latent_shape=SHAPE, hidden=32, output=8),
        train=MonitorTrainConfig(
            vae_steps=150,
            world_model_steps=300,
            logpzo_steps=150,
            rnd_steps=150,
            batch_size=16,
            lr=3e-3,
        ),
    )
    return models, curves, data


def test_training_all_stages_lowers_every_loss(trained: tuple) -> None:
    _, curves, _ = trained
    assert set(curves) == {"vae/fixed", "vae/wrist", "world_model", "logpzo", "rnd"}
    for name, losses in curves.items():
        assert np.mean(losses[-10:]) < np.mean(losses[:10]), name


def test_world_model_training_continues_from_a_copy_of_a_model(trained: tuple) -> None:
    models, curves, data = trained
    saved = models.world_model
    before = {k: v.clone() for k, v in saved.state_dict().items()}
    latents = demo_latents(models.vaes, data.features)
    more = MonitorTrainConfig(world_model_steps=100, batch_size=16, lr=3e-3)
    args = (latents, torch.from_numpy(data.actions), data.episodes)
    go_on, curve = train_world_model(*args, TINY_WM, more, np.random.default_rng(1), start=saved)
    assert go_on is not saved and not go_on.training
    assert all(torch.equal(v, saved.state_dict()[k]) for k, v in before.items())
    assert np.mean(curve[-20:]) < np.mean(curves["world_model"][:20])
    with pytest.raises(ValueError, match="is not"):
        train_world_model(
            *args, replace(TINY_WM, horizon=1), more, np.random.default_rng(1), start=saved
        )


def episode_latents(models, data: MonitorData, episode: int) -> tuple[torch.Tensor, torch.Tensor]:  # type: ignore[no-untyped-def]
    frames = np.flatnonzero(data.episodes == episode)
    z = models.latents("wrist", torch.from_numpy(data.features["wrist"][frames]))
    return z, torch.from_numpy(data.actions[frames])


@pytest.mark.parametrize("name", sorted(SCORERS))
def test_a_perturbed_endpoint_scores_higher_than_a_nominal_one(trained: tuple, name: str) -> None:
    models, _, data = trained
    z, a = episode_latents(models, data, 0)
    scorer = make_scorer(name, models, SolverConfig("euler", 8))
    ends = torch.arange(10, 18)
    first = ends - 3
    history = z[first[:, None] + torch.arange(2)[None, :]]
    actions = a[(ends - 2)[:, None] + torch.arange(2)[None, :]]
    nominal = scorer.score("wrist", Window(history, actions, z[ends]))
    perturbed = scorer.score(
        "wrist", Window(history, actions, z[ends] + 3.0 * torch.randn_like(z[ends]))
    )
    assert float(perturbed.median()) > float(nominal.median())


def test_online_monitor_matches_batch_scoring_of_the_same_episode(trained: tuple) -> None:
    """Scores, the joint view and the progress-dependent limits, step by step as in a run,
    equal the whole episode's scored at once as in a study."""
    models, _, data = trained
    frames = np.flatnonzero(data.episodes == 1)
    latents = {
        v: models.latents(v, torch.from_numpy(data.features[v][frames])) for v in models.views
    }
    features = progress_features({v: z.numpy() for v, z in latents.items()}, data.actions[frames])
    progress = ProgressModel.fit([features])
    along = progress.predict(features)
    fake = {v: np.linspace(1.0, 2.0, len(frames)) for v in models.views}  # reference scores
    norms = {s: Normalisation.fit("progress", [(fake, along)], models.views) for s in SCORERS}
    thresholds = {"wm-nc": {"wrist": 0.0, "both": 0.0}}
    monitor = OnlineMonitor(
        models, sorted(SCORERS), thresholds, normalisations=norms, progress=progress
    )
    steps = [
        monitor.update({v: latents[v][t] for v in models.views}, data.actions[frames[t]])
        for t in range(len(frames))
    ]
    window = models.history + models.horizon
    assert all(s.scores["wm-nc"]["wrist"] is None for s in steps[: window - 1])
    assert steps[window - 1].scores["wm-nc"]["wrist"] is not None
    first = steps[window - 1]
    assert first.alarms["wm-nc"]["wrist"] and first.alarms["wm-nc"]["both"]
    assert not first.alarms["rnd"]["wrist"] and not first.alarms["rnd"]["both"]
    actions = torch.from_numpy(data.actions[frames])

    def online(name: str, view: str) -> np.ndarray:
        return np.array(
            [np.nan if s.scores[name][view] is None else s.scores[name][view] for s in steps]
        )

    for name in SCORERS:
        offline = {
            v: batch_scores(make_scorer(name, models), v, latents[v], actions).numpy()
            for v in models.views
        }
        for view in models.views:
            np.testing.assert_allclose(online(name, view), offline[view], rtol=1e-4, atol=1e-5)
        joint = norms[name].apply(offline, along)["both"]
        np.testing.assert_allclose(online(name, "both"), joint, rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose([s.progress for s in steps], along, rtol=1e-6)
    limits = [s.limits["wm-nc"]["wrist"] for s in steps]  # 0 times the progress scale
    assert limits == [0.0] * len(steps) and "fixed" not in steps[0].limits["wm-nc"]


@pytest.mark.parametrize("statistic", ["score", "mean3", "cusum"])
def test_online_alarms_are_where_the_statistic_of_the_normalised_scores_crosses(
    trained: tuple, statistic: str
) -> None:
    """Judged step by step, the score is shown against a moving limit in raw units, and it
    alarms exactly where the alarm statistic of the normalised scores (as a study and the
    calibration compute it) exceeds the threshold; the joint view too."""
    models, _, data = trained
    frames = np.flatnonzero(data.episodes == 1)
    latents = {
        v: models.latents(v, torch.from_numpy(data.features[v][frames])) for v in models.views
    }
    features = progress_features({v: z.numpy() for v, z in latents.items()}, data.actions[frames])
    progress = ProgressModel.fit([features])  # needed by a progress threshold, not used here
    rng = np.random.default_rng(4)
    steps = 80
    along = np.linspace(0.0, 1.0, steps)
    raw = {v: rng.uniform(1.0, 2.0, steps) * (1.0 + along) for v in models.views}
    for v in models.views:
        raw[v][:3] = np.nan
        raw[v][50:] *= 1.6
    reference = [({v: rng.uniform(1.0, 2.0, steps) * (1 + along) for v in models.views}, along)]
    norm = Normalisation.fit("progress", reference, models.views)
    thresholds = {"wm-nc": {"wrist": 1.2, "both": 3.0}}
    monitor = OnlineMonitor(
        models,
        ["wm-nc"],
        thresholds,
        normalisations={"wm-nc": norm},
        progress=progress,
        statistic=statistic,
    )
    judged = []
    for t in range(steps):
        scores = {v: None if np.isnan(raw[v][t]) else float(raw[v][t]) for v in models.views}
        judged.append(monitor.judge(t, {"wm-nc": scores}, float(along[t])))
    normalised = norm.apply(raw, along)
    for view, threshold in thresholds["wm-nc"].items():
        crossed = np.nan_to_num(alarm_series(statistic, normalised[view]), nan=-np.inf) > threshold
        alarms = np.array([step.alarms["wm-nc"][view] for step in judged])
        np.testing.assert_array_equal(alarms, crossed)
        assert alarms.any() and not alarms.all()
    if statistic == "score":  # the paper's rule: a limit that only follows progress
        limits = [step.limits["wm-nc"]["wrist"] for step in judged]
        np.testing.assert_allclose(limits, norm.raw_limit("wrist", 1.2, along))


def test_window_ends_stay_inside_episodes() -> None:
    episodes = np.array([0] * 6 + [1] * 3)
    assert window_ends(episodes, history=2, horizon=2).tolist() == [1, 2, 3]


def test_monitor_round_trips_and_refuses_another_encoder(trained: tuple, tmp_path: Path) -> None:
    models, _, data = trained
    save_models(tmp_path, models, {"task": "synthetic"})
    loaded = load_models(tmp_path, "test-encoder@000")
    z, a = episode_latents(models, data, 2)
    for name in SCORERS:
        torch.testing.assert_close(
            batch_scores(make_scorer(name, loaded), "wrist", z, a),
            batch_scores(make_scorer(name, models), "wrist", z, a),
            equal_nan=True,
        )
    with pytest.raises(MonitorCheckpointError, match="made with encoder test-encoder@000"):
        load_models(tmp_path, "dinov2_vits14[random-init]@1")
    (tmp_path / "monitor.safetensors").write_bytes(b"broken")
    with pytest.raises(MonitorCheckpointError, match="cannot load monitor"):
        load_models(tmp_path, "test-encoder@000")
    assert math.isfinite(float(conformal_threshold([1.0] * 19, 0.05)))
