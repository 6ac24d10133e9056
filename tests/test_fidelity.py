"""The paper's variants: regressed place arguments, the Keras-faithful recipe."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from src.models.networks import RecurrentNet
from src.policies.lstm import BatchPlanner, Planner
from src.task import world
from src.task.events import Event
from src.training.builder import build
from src.training.run import run_training
from tests.helpers import compose_train

GRID = 10


@pytest.fixture(scope="module")
def regression_checkpoint(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("regression")
    cfg = compose_train(
        [
            "debug=tiny",
            "~logger",
            "test=false",
            "encoding=continuous",
            "model.arg_head=regression",
            "data.n_train=200",
            "trainer.max_epochs=3",
        ],
        tmp,
    )
    metrics = run_training(cfg)
    return tmp / "out" / "checkpoints" / "best.ckpt", metrics


def test_regression_run_records_its_head_and_scores_decoded_cells(regression_checkpoint):
    path, metrics = regression_checkpoint
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    assert ckpt["policy_spec"]["net"]["arg_head"] == "regression"
    assert ckpt["state_dict"]["net.x_head.weight"].shape == (1, 50)  # one output per coordinate
    # A squared error in the [0, 1] scale is bounded by 1, a 10-way cross-entropy starts near 2.3.
    assert 0.0 <= metrics["val/arg_loss"] < 1.0
    assert 0.0 <= metrics["val/arg_acc"] <= 1.0 and 0.0 <= metrics["val/place_acc"] <= metrics["val/arg_acc"]


def _episode_obs(seed: int, steps: int = 12) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        cells = rng.choice(GRID * GRID, 3, replace=False)
        a, b, t = ((int(c) // GRID, int(c) % GRID) for c in cells)
        out.append({"cube_a": a, "cube_b": b, "gripper_full": bool(rng.integers(2)), "temp": t})
    return out


@pytest.mark.parametrize("head", ["regression", "classification"])
def test_planner_steps_equal_the_full_forward_and_the_batch_path(regression_checkpoint, head):
    if head == "regression":
        planner = Planner.from_checkpoint(regression_checkpoint[0])
    else:
        from src.data.encoding import build_encoder

        torch.manual_seed(0)
        encoder = build_encoder("continuous", GRID)
        planner = Planner(RecurrentNet(encoder.input_size, GRID, arg_head=head), encoder)
    assert planner.net.arg_head == head
    # Larger weights spread the sigmoid outputs over many cells, so the test sees more than one.
    with torch.no_grad():
        for p in planner.net.parameters():
            p.mul_(3.0)
    planner = Planner(planner.net, planner.encoder)
    batch = BatchPlanner(planner)
    for seed in range(3):
        episode = _episode_obs(seed)
        values = torch.tensor([[*o["cube_a"], *o["cube_b"], int(o["gripper_full"]), *o["temp"]] for o in episode])
        with torch.no_grad():
            a_out, px, py, _ = planner.net(planner.encoder.encode(values).unsqueeze(0))
        cells = planner.net.place_cells(px, py)[0]
        assert ((0 <= cells) & (cells < GRID)).all()
        planner.reset()
        batch.reset(1)
        for t, obs in enumerate(episode):
            d = planner.act(obs)
            assert d.action == world.ACTIONS[int(a_out[0, t].argmax())]
            actions, places = batch.act(values[t : t + 1].numpy())
            assert int(actions[0]) == world.ACTIONS.index(d.action)
            # The place heads answer on every step; the decision carries the cell on Place steps only.
            assert tuple(int(v) for v in places[0]) == tuple(int(v) for v in cells[t])
            if d.action == "Place":
                assert (d.x, d.y) == tuple(int(v) for v in cells[t])


def test_regression_decodes_to_the_nearest_cell():
    net = RecurrentNet(7, GRID, arg_head="regression")
    values = torch.tensor([0.0, 0.05, 0.056, 0.5, 0.94, 1.0]).view(1, -1, 1)
    assert net.place_cells(values, values)[0, :, 0].tolist() == [0, 0, 1, 4, 8, 9]  # 0.5 * 9 = 4.5 -> 4 (to even)


def test_keras_init_is_applied():
    net = RecurrentNet(61, GRID, init="keras")
    h = net.rnn.hidden_size
    for k in range(3):
        w = getattr(net.rnn, f"weight_hh_l{k}")
        assert torch.allclose(w.T @ w, torch.eye(h), atol=1e-5)  # orthogonal columns: Keras's kernel rows
        b_ih, b_hh = getattr(net.rnn, f"bias_ih_l{k}"), getattr(net.rnn, f"bias_hh_l{k}")
        assert (b_ih[h : 2 * h] == 1).all() and (b_ih[:h] == 0).all() and (b_ih[2 * h :] == 0).all()
        assert (b_hh == 0).all()
    fan_in, fan_out = 61, 4 * h
    limit = (6 / (fan_in + fan_out)) ** 0.5  # glorot-uniform
    w_ih = net.rnn.weight_ih_l0
    assert w_ih.abs().max() <= limit and w_ih.abs().max() > 0.9 * limit
    assert (net.action_head.bias == 0).all()
    default = RecurrentNet(61, GRID)
    assert not (default.rnn.bias_ih_l0[h : 2 * h] == 1).all()


def test_paper_keras_loss_is_the_equal_weight_sum_of_three_cross_entropies(tmp_path):
    cfg = compose_train(["experiment=paper_keras", "~logger"], tmp_path)
    assert cfg.model.optimizer.eps == 1e-7
    torch.manual_seed(0)
    encoder, _, module = build(cfg)
    assert module.net.rnn.bias_ih_l0[50:100].eq(1).all()  # paper_keras really builds the Keras init
    optimizer = module.configure_optimizers()
    assert optimizer.defaults["eps"] == 1e-7
    gen = torch.Generator().manual_seed(1)
    b, t = 3, 6
    obs = torch.rand(b, t, encoder.input_size, generator=gen)
    action = torch.randint(0, 4, (b, t), generator=gen)
    action[0, 4:] = -1  # padding
    action[1, 5:] = -1
    place = torch.randint(0, GRID, (b, t, 2), generator=gen)
    place[action != world.PLACE] = -1
    batch = {"obs": obs, "action": action, "place": place, "mask": action >= 0, "place_mask": action == world.PLACE}
    assert batch["place_mask"].any()
    loss = module._step(batch, "train")
    a, x, y, _ = module.net(obs)
    real, places = batch["mask"], batch["place_mask"]
    expected = (
        F.cross_entropy(a[real], action[real])
        + F.cross_entropy(x[places], place[..., 0][places])
        + F.cross_entropy(y[places], place[..., 1][places])
    )
    assert torch.allclose(loss, expected, atol=1e-6)


def test_failure_signal_on_the_grid_the_encoder_and_the_dataset():
    from src.data.encoding import build_encoder, with_reports
    from src.data.generator import run_expert_episode
    from src.envs.grid import GridWorld
    from src.task.decision import Decision
    from src.task.observation import REPORT_LABELS, validate_observation

    env = GridWorld(GRID, world.FailureModel(1.0, 1.0, 0.0))
    obs = env.reset(seed=0)
    assert obs["last_report"] == "ok"
    obs, info = env.step(Decision("PickA"))
    assert obs["last_report"] == "pick_slip" and not obs["gripper_full"]
    env.failures = world.FailureModel(0.0, 1.0, 0.0)
    obs, _ = env.step(Decision("PickA"))
    assert obs["last_report"] == "ok" and obs["gripper_full"]
    obs, _ = env.step(Decision("Place", *env.state.temp))
    assert obs["last_report"] == "misplace"
    values = validate_observation(obs, GRID, with_report=True)
    assert len(values) == 8 and values[7] == REPORT_LABELS.index("misplace")
    with pytest.raises(ValueError, match="last_report"):
        validate_observation({k: v for k, v in obs.items() if k != "last_report"}, GRID, with_report=True)
    with pytest.raises(ValueError, match="not allowed"):
        validate_observation({**obs, "last_report": "dropped"}, GRID, with_report=True)
    for name, base in (("discrete", 6 * GRID + 1), ("continuous", 7)):
        plain, signal = build_encoder(name, GRID), build_encoder(name, GRID, failure_signal=True)
        assert (plain.input_size, signal.input_size) == (base, base + 3)
        x = signal.encode_one(values)
        assert x[base:].tolist() == [0.0, 0.0, 1.0]  # one-hot of misplace
        assert np.array_equal(x[:base], plain.encode_one(values[:7]))
        assert np.array_equal(signal.encode(torch.tensor([values]))[0].numpy(), x)
        assert signal.config()["failure_signal"] is True and "failure_signal" not in plain.config()
    # Training data: each step carries the report of the step before it.
    ep = run_expert_episode(GRID, np.random.default_rng(3), world.FailureModel(0.5, 0.5, 0.0))
    obs8 = with_reports(ep.obs[None], ep.event[None], ep.action[None])[0]
    assert obs8.shape == (len(ep), 8) and obs8[0, 7] == 0
    for t in range(1, len(ep)):
        expected = {Event.PICK_SLIP: "pick_slip", Event.MISPLACE: "misplace"}.get(int(ep.event[t - 1]), "ok")
        assert REPORT_LABELS[obs8[t, 7]] == expected
    assert (obs8[:, 7] > 0).any()


def test_failure_signal_run_and_planner(tmp_path):
    cfg = compose_train(["debug=tiny", "~logger", "test=false", "encoding.failure_signal=true"], tmp_path)
    run_training(cfg)
    planner = Planner.from_checkpoint(tmp_path / "out" / "checkpoints" / "best.ckpt")
    assert planner.encoder.failure_signal and planner.net.rnn.input_size == 6 * GRID + 1 + 3
    obs = {"cube_a": (1, 1), "cube_b": (8, 8), "gripper_full": False, "temp": (5, 5)}
    with pytest.raises(ValueError, match="failure_signal"):
        planner.act(obs)
    assert planner.act({**obs, "last_report": "ok"}).action in world.ACTIONS
    # The batched grid rollout feeds the same reports.
    from src.evaluation.rollout import rollout_batch

    out = rollout_batch(BatchPlanner(planner), 20, world.FailureModel(0.2, 0.2, 0.0), GRID, 30, seed=0)
    assert out["steps"].min() >= 1
