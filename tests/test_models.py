import urllib.error

import pytest
import torch
import torchvision
from hydra.utils import instantiate

from evsteer.models import CNNLSTM, ImageNetWeightsError, PilotNet, SteeringResNet, load_imagenet_state_dict
from evsteer.models.resnet import adapt_first_conv
from evsteer.tables.spec import compose_job

torch.set_num_threads(1)


@pytest.mark.parametrize(
    "make, shape",
    [
        (lambda s: SteeringResNet("resnet18", 256, s), (2, 64, 86)),
        (lambda s: SteeringResNet("resnet18", 256, s), (1, 48, 48)),
        (lambda s: SteeringResNet("resnet50", 1024, s), (2, 64, 64)),
        (lambda s: PilotNet(s), (1, 66, 200)),
        (lambda s: PilotNet(s), (1, 64, 86)),
    ],
)
def test_forward_backward_one_angle_per_sample(make, shape):
    net = make(shape)
    x = torch.rand(3, *shape)
    y = net(x)
    assert y.shape == (3,)
    y.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())


def test_cnn_lstm_regresses_the_last_step_of_a_sequence():
    net = CNNLSTM((1, 64, 86))
    x = torch.rand(2, 5, 1, 64, 86)
    y = net(x)
    assert y.shape == (2,)
    y.sum().backward()
    assert net.lstm.hidden_size == 64
    assert all(p.grad is not None for p in net.parameters())
    # the prediction depends on earlier windows through the LSTM state
    changed = x.clone()
    changed[:, 0] = 1.0 - changed[:, 0]
    assert not torch.allclose(net(changed), y)


def test_resnet_head_matches_the_paper():
    for arch, width, hidden in (("resnet18", 512, 256), ("resnet50", 2048, 1024)):
        net = SteeringResNet(arch, hidden, (2, 64, 64))
        linears = [m for m in net.head if isinstance(m, torch.nn.Linear)]
        assert [(m.in_features, m.out_features) for m in linears] == [(width, hidden), (hidden, 1)]
        assert isinstance(net.head[1], torch.nn.ReLU)
        assert net.features.conv1.in_channels == 2


@pytest.mark.parametrize("arch, last_bn", [("resnet18", "bn2"), ("resnet50", "bn3")])
def test_zero_init_residual_starts_every_block_as_identity(arch, last_bn):
    zero = SteeringResNet(arch, 8, (2, 32, 32), zero_init_residual=True)
    plain = SteeringResNet(arch, 8, (2, 32, 32))
    blocks = [m for m in zero.features.modules() if hasattr(m, last_bn)]
    assert blocks and all(not getattr(b, last_bn).weight.any() for b in blocks)
    assert all(getattr(b, last_bn).weight.all() for b in plain.features.modules() if hasattr(b, last_bn))


def test_pilotnet_layers_and_small_input_error():
    net = PilotNet((1, 66, 200))
    convs = [m for m in net.features if isinstance(m, torch.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0]) for c in convs] == [
        (24, 5, 2),
        (36, 5, 2),
        (48, 5, 2),
        (64, 3, 1),
        (64, 3, 1),
    ]
    widths = [m.out_features for m in net.head if isinstance(m, torch.nn.Linear)]
    assert widths == [100, 50, 10, 1]
    assert net.head[1].in_features == 1152  # 64 x 1 x 18 at the original 66 x 200 input
    with pytest.raises(ValueError, match="at least 61 x 61 pixels, got 32 x 43"):
        PilotNet((1, 32, 43))


@pytest.mark.parametrize("batch_norm", [True, False])
def test_pilotnet_trunk_batch_norm_option(batch_norm):
    layers = list(PilotNet((1, 64, 86), batch_norm=batch_norm).features)
    kinds = [type(m).__name__ for m in layers]
    block = ["Conv2d", "BatchNorm2d", "ReLU"] if batch_norm else ["Conv2d", "ReLU"]
    assert kinds == block * 5
    assert all((c.bias is None) == batch_norm for c in layers if isinstance(c, torch.nn.Conv2d))
    lstm_trunk = CNNLSTM((1, 64, 86), batch_norm=batch_norm).encoder[0]
    assert [type(m).__name__ for m in lstm_trunk] == kinds


@pytest.mark.parametrize("arch, in_channels", [("resnet18", 2), ("resnet18", 1), ("resnet50", 2)])
def test_imagenet_conversion_from_a_local_state_dict(tmp_path, arch, in_channels):
    torch.manual_seed(1)
    reference = getattr(torchvision.models, arch)(weights=None)
    path = tmp_path / f"{arch}.pth"
    torch.save(reference.state_dict(), path)

    net = SteeringResNet(arch, 256, (in_channels, 64, 64), imagenet_state=load_imagenet_state_dict(arch, path))
    conv1 = net.features.conv1.weight
    assert conv1.shape == (64, in_channels, 7, 7)
    rgb_mean = reference.conv1.weight.mean(dim=1)
    for c in range(in_channels):
        torch.testing.assert_close(conv1[:, c], rgb_mean)
    ours = net.features.state_dict()
    for key, value in reference.state_dict().items():
        if key != "conv1.weight" and not key.startswith("fc."):
            torch.testing.assert_close(ours[key], value)


def test_adapt_first_conv_averages_then_duplicates():
    weight = torch.arange(2 * 3 * 1 * 1, dtype=torch.float32).view(2, 3, 1, 1)
    adapted = adapt_first_conv(weight, 2)
    assert adapted[:, :, 0, 0].tolist() == [[1.0, 1.0], [4.0, 4.0]]


def test_missing_weights_say_how_to_provide_them(monkeypatch, tmp_path):
    def offline(self, *args, **kwargs):
        raise urllib.error.URLError("Name or service not known")

    monkeypatch.setattr(torchvision.models.WeightsEnum, "get_state_dict", offline)
    with pytest.raises(ImageNetWeightsError) as err:
        load_imagenet_state_dict("resnet50")
    message = str(err.value)
    assert "init.weights_path=" in message and "resnet50-" in message and "init=random" in message

    with pytest.raises(ImageNetWeightsError, match="names no file"):
        load_imagenet_state_dict("resnet18", tmp_path / "missing.pth")
    bad = tmp_path / "bad.pth"
    torch.save({"something": torch.zeros(1)}, bad)
    with pytest.raises(ImageNetWeightsError, match="bad.pth: not a torchvision resnet18 state dict"):
        load_imagenet_state_dict("resnet18", bad)


@pytest.mark.parametrize(
    "arm, override, has_batch_norm",
    [
        ("bojarski", [], True),
        ("cnn_lstm", [], True),
        ("bojarski", ["model.net.batch_norm=false"], False),
    ],
)
def test_the_baselines_config_builds_them_batch_normalised(arm, override, has_batch_norm):
    cfg = compose_job(["preset=cpu", f"+arm={arm}", *override])
    net = instantiate(cfg.model.net, input_shape=(1, *cfg.preparation.output_size))
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules()) == has_batch_norm
