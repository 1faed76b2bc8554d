import threading
import time
from collections import namedtuple

import pytest
import torch

from uwdepth.config import AugmentConfig, CorrConfig, LossConfig, LvwConfig, ModelConfig
from uwdepth.method import lanes as lanes_module
from uwdepth.method.lanes import NetworkLanes, backward_networks, lanes_for
from uwdepth.method.train import training_losses
from uwdepth.models.build import build_networks


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_each_lane_has_its_own_thread_count_and_the_caller_keeps_its(two_threads):
    torch.set_num_threads(3)
    with NetworkLanes(3) as lanes:
        assert torch.get_num_threads() == 3
        counts = lanes.run(torch.get_num_threads, torch.get_num_threads)
        names = lanes.run(lambda: threading.current_thread().name, lambda: threading.current_thread().name)
        assert counts == (2, 1) == lanes.lane_threads
        assert names[0] != names[1] and threading.current_thread().name not in names
        assert torch.get_num_threads() == 3
        assert lanes.run(torch.get_num_threads, torch.get_num_threads) == (2, 1)


def test_a_lane_that_raises_raises_in_the_caller_after_both_finish(two_threads):
    finished = []

    def slow():
        time.sleep(0.2)
        finished.append("second")

    def fails():
        raise ValueError("lane failed")

    with NetworkLanes(2) as lanes:
        with pytest.raises(ValueError, match="lane failed"):
            lanes.run(fails, slow)
        assert finished == ["second"]


def test_the_lanes_run_at_once_and_stop_with_their_context(two_threads):
    meet = threading.Barrier(2, timeout=10)  # one after the other, the first would wait alone and break it
    with lanes_for(torch.device("cpu"), ModelConfig()) as lanes:
        assert lanes.run(meet.wait, meet.wait) in ((0, 1), (1, 0))
    assert not [t for t in threading.enumerate() if t.name.startswith("uwdepth-lane")]


def test_lanes_take_the_callers_grad_mode(two_threads):
    x = torch.ones(3, requires_grad=True)
    with NetworkLanes(2) as lanes:
        with torch.no_grad():
            a, b = lanes.run(lambda: x * 2, lambda: x + 1)
        assert not a.requires_grad and not b.requires_grad
        a, b = lanes.run(lambda: x * 2, lambda: x + 1)
        assert a.requires_grad and b.requires_grad


def test_backward_through_lanes_gives_one_backwards_gradients(two_threads):
    torch.manual_seed(0)
    first, second = torch.nn.Linear(5, 4), torch.nn.Linear(5, 3)
    x = torch.randn(6, 5)

    def loss_of(a, b):
        return (a["out"].sin().sum() * b[0].cos().mean()) + b[1].pow(2).sum()

    loss_of({"out": first(x)}, [second(x), second(x) * 2]).backward()
    expected = [p.grad.clone() for p in (*first.parameters(), *second.parameters())]
    for p in (*first.parameters(), *second.parameters()):
        p.grad = None
    with NetworkLanes(2) as lanes:
        a, b = lanes.forward(lambda: {"out": first(x)}, lambda: [second(x), second(x) * 2])
        assert a["out"].is_leaf and all(t.is_leaf for t in b)
        lanes.backward(loss_of(a, b))
        with pytest.raises(RuntimeError, match="needs a forward"):
            lanes.backward(loss_of(a, b))
    got = [p.grad for p in (*first.parameters(), *second.parameters())]
    assert all(torch.allclose(g, e, rtol=1e-6, atol=1e-7) for g, e in zip(got, expected))


def test_a_forward_not_carried_back_is_refused_not_half_trained(two_threads):
    net = torch.nn.Linear(3, 2)
    x = torch.randn(4, 3)
    with NetworkLanes(2) as lanes:
        a, _ = lanes.forward(lambda: net(x), lambda: None)
        a.sum().backward()  # the leaves' gradients only: the network got none
        assert net.weight.grad is None
        with pytest.raises(RuntimeError, match="not carried back"):
            lanes.forward(lambda: net(x), lambda: None)
        lanes.discard()
        lanes.forward(lambda: net(x), lambda: None)
        lanes.discard()
        with torch.no_grad():  # a forward without gradients leaves nothing to carry back
            lanes.forward(lambda: net(x), lambda: None)
            lanes.forward(lambda: net(x), lambda: None)


def test_namedtuples_and_errors_in_a_lanes_backward(two_threads):
    Pair = namedtuple("Pair", "left right")
    net = torch.nn.Linear(3, 2)
    x = torch.randn(4, 3)

    class Boom(torch.autograd.Function):
        @staticmethod
        def forward(ctx, t):
            return t.clone()

        @staticmethod
        def backward(ctx, grad):
            raise ValueError("backward failed")

    with NetworkLanes(2) as lanes:
        pair, out = lanes.forward(lambda: Pair(net(x), 1), lambda: Boom.apply(net(x)))
        assert isinstance(pair, Pair) and pair.left.is_leaf and pair.right == 1
        with pytest.raises(ValueError, match="backward failed"):
            lanes.backward(pair.left.sum() + out.sum())


def test_a_training_step_through_lanes_matches_the_step_without(two_threads):
    model = ModelConfig(width=0.25, pose_width=0.25)
    loss = LossConfig(automask=True, lvw=LvwConfig(enabled=True, kernel=3), corr=CorrConfig(enabled=True))
    torch.manual_seed(0)
    nets = build_networks(model)
    nets.depth.to(memory_format=torch.channels_last)  # as training runs them
    nets.pose.to(memory_format=torch.channels_last)
    B, H, W = 2, 32, 64
    frames = torch.rand(B, 3, 3, H, W, generator=torch.Generator().manual_seed(0))
    K = torch.eye(4).repeat(B, 1, 1)
    K[:, 0, 0] = K[:, 1, 1] = 1.2 * W
    K[:, 0, 2], K[:, 1, 2] = W / 2, H / 2
    batch = {"inputs": frames, "targets": frames, "prior": torch.rand(B, 1, H, W), "K": K, "inv_K": torch.linalg.inv(K)}
    params = list(nets.depth.parameters()) + list(nets.pose.parameters())

    def step(lanes):
        torch.set_num_threads(1)  # both sides at one thread per network, so only the split differs
        out = training_losses(nets.depth, nets.pose, batch, loss, model, frame_ids=(0, -1, 1),
                              noise_generator=torch.Generator().manual_seed(1), lanes=lanes)
        backward_networks(lanes, out["loss"])
        grads = [p.grad.clone() for p in params]
        for p in params:
            p.grad = None
        return float(out["loss"].detach()), grads

    plain_loss, plain = step(None)
    torch.set_num_threads(2)
    with NetworkLanes(2) as lanes:
        lanes_loss, split = step(lanes)
    assert lanes_loss == plain_loss
    assert all(torch.allclose(g, e, rtol=1e-5, atol=1e-8) for g, e in zip(split, plain))
    with NetworkLanes(2) as lanes, pytest.raises(ValueError, match="autocast"):
        training_losses(nets.depth, nets.pose, batch, loss, model, frame_ids=(0, -1, 1), lanes=lanes, autocast=True)


def test_lanes_only_where_they_pay(two_threads):
    cpu, resnet = torch.device("cpu"), ModelConfig()
    with lanes_for(cpu, resnet) as lanes:
        assert isinstance(lanes, NetworkLanes) and lanes.lane_threads == (1, 1)
    with lanes_for(cpu, ModelConfig(width=1.0, pose_width=1.0)) as lanes:
        assert lanes is not None
    for model in (ModelConfig(encoder="hrnet18", decoder="diffnet", width=1.0, pose_width=1.0),
                  ModelConfig(encoder="resnet34"), ModelConfig(width=0.5, pose_width=0.25)):
        with lanes_for(cpu, model) as lanes:
            assert lanes is None  # the depth network takes longer: one lane would wait
    with lanes_for(cpu, resnet, world=2) as lanes:
        assert lanes is None
    with lanes_for(torch.device("cuda"), resnet) as lanes:
        assert lanes is None
    torch.set_num_threads(1)
    with lanes_for(cpu, resnet) as lanes:
        assert lanes is None
    with pytest.raises(ValueError, match="at least 2"):
        NetworkLanes(1)


def test_training_uses_lanes_on_a_two_thread_cpu(two_threads, tiny_cache, tmp_path, monkeypatch):
    from uwdepth.data.cache import Cache
    from uwdepth.method.train import RunConfig, train

    used = []
    real_backward = lanes_module.NetworkLanes.backward

    def counting_backward(self, loss):
        used.append(self.lane_threads)
        return real_backward(self, loss)

    monkeypatch.setattr(lanes_module.NetworkLanes, "backward", counting_backward)
    run = RunConfig(model=ModelConfig(width=0.25, pose_width=0.25), loss=LossConfig(automask=True),
                    augment=AugmentConfig(), steps=2, batch_size=2,
                    checkpoint_every=2, log_every=1, device="cpu")
    summary = train(run, Cache(tiny_cache / "cache"), tmp_path / "out", tmp_path / "ck", progress=False)
    assert used == [(1, 1), (1, 1)]
    assert summary["steps"] == 2
