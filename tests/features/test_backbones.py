"""Feature backbones: EfficientNet-Lite0/1/2 (ImageNet weights), DINO / DINOv2 ViT-S, classical; and
the helpers of the proxy feature study."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import skimage.color
import skimage.data
import torch
import torch.nn.functional as F

from wvn.config import BackboneConfig, load_config_dict
from wvn.errors import CheckpointError, ConfigError, InputError, WeightsNotFoundError
from wvn.eval.feature_study import (
    Variant,
    fit_soft_logreg,
    format_table,
    path_trapezoid,
    positive_confidence,
    run_study,
    segment_labels,
    segment_means,
)
from wvn.features.backbones import Backbone, build_backbone
from wvn.features.backbones.base import IMAGENET_MEAN, IMAGENET_STD, normalize
from wvn.features.backbones.classical import ClassicalBackbone, classical_features, rgb_to_lab
from wvn.features.backbones.efficientnet_lite import (
    LITE0_STAGES,
    LITE_SPECS,
    EfficientNetLite,
    EfficientNetLite0,
    EfficientNetLiteBackbone,
    SameConv2d,
    default_lite_weights,
    lite_stages,
    load_lite0_weights,
    load_lite_weights,
    resample_to,
    stage_channels,
    stage_stride,
)
from wvn.features.backbones.vit import (
    VIT_SPECS,
    Attention,
    VisionTransformer,
    ViTBackbone,
    interpolate_pos_embed,
)

CAT_CLASSES = range(281, 286)  # ImageNet tabby, tiger cat, Persian, Siamese, Egyptian cat


# ---------------------------------------------------------------- EfficientNet-Lite0


@pytest.fixture(scope="module")
def lite0() -> EfficientNetLite0:
    net = EfficientNetLite0()
    load_lite0_weights(net)
    return net.eval()


def test_lite0_classifies_chelsea_as_a_cat(lite0: EfficientNetLite0) -> None:
    img = torch.from_numpy(skimage.data.chelsea()).permute(2, 0, 1)[None].float() / 255.0
    x = F.interpolate(img, size=(224, 224), mode="bilinear", antialias=True, align_corners=False)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    with torch.no_grad():
        top5 = lite0((x - mean) / std).topk(5).indices[0].tolist()
    assert top5[0] in CAT_CLASSES, top5
    assert sum(c in CAT_CLASSES for c in top5) >= 3, top5


def test_same_padding_is_tensorflow_style() -> None:
    conv = SameConv2d(1, 1, 3, stride=2)
    conv.weight.data.fill_(1.0)
    out = conv(torch.ones(1, 1, 4, 4))
    # TF SAME pads 0 before and 1 after: the first window lies fully inside, the last half out.
    assert out.shape == (1, 1, 2, 2)
    assert out[0, 0, 0, 0].item() == 9.0
    assert out[0, 0, 1, 1].item() == 4.0
    assert SameConv2d(1, 1, 5, stride=2)(torch.ones(1, 1, 7, 9)).shape[-2:] == (4, 5)


def test_edge_padding_removes_the_border_signature() -> None:
    # a uniform image has uniform features everywhere but where zero padding enters
    flat = torch.full((1, 3, 96, 96), 0.4)
    for padding, uniform in (("zeros", False), ("replicate", True), ("reflect", True)):
        f = EfficientNetLiteBackbone("lite0", (3, 5), padding=padding).extract(flat)[0]
        spread = (f - f[:, 3:4, 3:4]).abs().amax(dim=0)
        assert (spread.max().item() < 1e-4) is uniform, padding
        assert spread[3, 3].item() == 0.0  # the interior agrees in every mode
    # stride 1 keeps its size, stride 2 the SAME rule, with every padding
    for padding in ("zeros", "replicate", "reflect"):
        conv = SameConv2d(1, 1, 3, stride=2, padding=padding)
        assert conv(torch.ones(1, 1, 7, 9)).shape[-2:] == (4, 5)
        assert SameConv2d(1, 1, 5, padding=padding)(torch.ones(1, 1, 7, 9)).shape[-2:] == (7, 9)
    conv = SameConv2d(1, 1, 3, stride=2, padding="replicate")
    conv.weight.data.fill_(1.0)
    assert conv(torch.ones(1, 1, 4, 4))[0, 0, 1, 1].item() == 9.0  # the edge, not zeros, fills in


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA GPU is usable here")
def test_a_cuda_device_without_a_gpu_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="no CUDA GPU is usable here"):
        build_backbone(BackboneConfig(device="cuda"), random_init=True)
    with pytest.raises(ConfigError, match="not a torch device"):
        build_backbone(BackboneConfig(device="gpu0"), random_init=True)


def test_lite0_weight_errors(tmp_path: Path, lite0: EfficientNetLite0) -> None:
    with pytest.raises(WeightsNotFoundError, match=r"nope\.pth"):
        load_lite0_weights(EfficientNetLite0(), tmp_path / "nope.pth")
    good = tmp_path / "good.pth"
    torch.save(lite0.state_dict(), good)
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(good.read_bytes()[:100_000])
    with pytest.raises(CheckpointError, match=r"truncated\.pth.*truncated or not a torch file"):
        load_lite0_weights(EfficientNetLite0(), truncated)
    state = dict(lite0.state_dict())
    state["_fc.extra"] = state.pop("_fc.bias")
    bad = tmp_path / "bad.pth"
    torch.save(state, bad)
    with pytest.raises(CheckpointError, match=r"do not match.*_fc\.bias"):
        load_lite0_weights(EfficientNetLite0(), bad)


@pytest.mark.parametrize(
    ("layers", "stride", "size", "expected"),
    [
        ((3,), None, (448, 448), (40, 8, (56, 56))),
        ((5,), None, (224, 224), (112, 16, (14, 14))),
        ((3, 5), None, (100, 150), (152, 8, (13, 19))),
        ((3, 5), 16, (224, 224), (152, 16, (14, 14))),
        ((2, 3, 5), 8, (64, 96), (176, 8, (8, 12))),
    ],
)
def test_lite0_backbone_shapes(
    layers: tuple[int, ...],
    stride: int | None,
    size: tuple[int, int],
    expected: tuple[int, int, tuple[int, int]],
) -> None:
    net = build_backbone(
        BackboneConfig(name="efficientnet_lite0", layers=layers, feature_stride=stride),
        random_init=True,
    )
    dim, s, hw = expected
    assert (net.feature_dim, net.stride, net.output_size(*size)) == (dim, s, hw)
    out = net(torch.rand(1, 3, *size))
    assert out.shape == (1, dim, *hw) and out.dtype == torch.float32


def test_lite0_multiscale_is_the_stages_concatenated() -> None:
    torch.manual_seed(0)
    x = torch.rand(1, 3, 96, 128)
    both = build_backbone(BackboneConfig(name="efficientnet_lite0", layers=(3, 5)))(x)
    s3 = build_backbone(BackboneConfig(name="efficientnet_lite0", layers=(3,)))(x)
    s5 = build_backbone(BackboneConfig(name="efficientnet_lite0", layers=(5,)))(x)
    assert torch.allclose(both[:, :40], s3, atol=1e-5)
    up = F.interpolate(s5, size=s3.shape[-2:], mode="bilinear", align_corners=False)
    assert torch.allclose(both[:, 40:], up, atol=1e-5)
    assert both[:, 40:].std() > 0.01  # the pretrained features are not degenerate


def test_resample_to_pools_or_upsamples() -> None:
    x = torch.arange(16.0).view(1, 1, 4, 4)
    assert torch.equal(resample_to(x, (2, 2)), F.avg_pool2d(x, 2))
    assert resample_to(x, (8, 8)).shape == (1, 1, 8, 8)


def test_backbones_are_frozen_and_stay_in_eval() -> None:
    net = build_backbone(BackboneConfig(), random_init=True)
    parent = torch.nn.Sequential(net)
    parent.train()
    assert not net.training and not any(m.training for m in net.modules())
    assert not any(p.requires_grad for p in net.parameters())
    assert not build_backbone(BackboneConfig(name="classical")).training


def test_backbone_rejects_bad_images() -> None:
    net = build_backbone(BackboneConfig(name="classical"))
    with pytest.raises(InputError, match=r"floating point.*uint8"):
        net(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))
    with pytest.raises(InputError, match=r"\(B, 3, H, W\), got \(3, 32, 32\)"):
        net(torch.zeros(3, 32, 32))
    vit = build_backbone(BackboneConfig(name="dino_vits16"), random_init=True)
    with pytest.raises(InputError, match="at least 16x16"):
        vit(torch.zeros(1, 3, 8, 64))


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match=r"backbone\.layers"):
        load_config_dict({"backbone": {"layers": [3, 9]}})
    with pytest.raises(ConfigError, match=r"backbone\.feature_stride.*got 12"):
        BackboneConfig(feature_stride=12)
    with pytest.raises(ConfigError, match=r"backbone\.name must be one of .*'resnet'"):
        build_backbone(BackboneConfig(name="resnet"))  # type: ignore[arg-type]


# ---------------------------------------------------------------- ViT-S (DINO, DINOv2)


def _official_keys(layer_scale: bool, mask_token: bool) -> set[str]:
    keys = {"cls_token", "pos_embed", "patch_embed.proj.weight", "patch_embed.proj.bias"}
    keys |= {"norm.weight", "norm.bias"} | ({"mask_token"} if mask_token else set())
    parts = ["norm1", "attn.qkv", "attn.proj", "norm2", "mlp.fc1", "mlp.fc2"]
    for i in range(12):
        keys |= {f"blocks.{i}.{p}.{wb}" for p in parts for wb in ("weight", "bias")}
        if layer_scale:
            keys |= {f"blocks.{i}.ls1.gamma", f"blocks.{i}.ls2.gamma"}
    return keys


@pytest.mark.parametrize(
    ("name", "n_keys", "pos_tokens", "patch"),
    [("dino_vits8", 150, 785, 8), ("dino_vits16", 150, 197, 16), ("dinov2_vits14", 175, 1370, 14)],
)
def test_vit_state_dict_matches_official_format(
    name: str, n_keys: int, pos_tokens: int, patch: int
) -> None:
    spec = VIT_SPECS[name]
    state = VisionTransformer(spec).state_dict()
    assert set(state) == _official_keys(spec.layer_scale, spec.mask_token)
    assert len(state) == n_keys
    assert state["pos_embed"].shape == (1, pos_tokens, 384)
    assert state["patch_embed.proj.weight"].shape == (384, 3, patch, patch)
    assert state["blocks.11.attn.qkv.weight"].shape == (1152, 384)
    assert state["blocks.0.mlp.fc1.weight"].shape == (1536, 384)
    assert sum(v.numel() for k, v in state.items() if k != "pos_embed") == pytest.approx(
        21.6e6, rel=0.03
    )


@pytest.fixture(scope="module")
def vit_checkpoints(
    tmp_path_factory: pytest.TempPathFactory,
) -> dict[str, tuple[Path, VisionTransformer]]:
    """Format-true full-size checkpoints of random ViT-S/16 and DINOv2 ViT-S/14, written once."""
    out = {}
    torch.manual_seed(1)
    for name in ("dino_vits16", "dinov2_vits14"):
        src = VisionTransformer(VIT_SPECS[name])
        path = tmp_path_factory.mktemp(name) / VIT_SPECS[name].checkpoint
        torch.save(src.state_dict(), path)
        out[name] = (path, src)
    return out


@pytest.mark.parametrize(
    ("name", "size", "grid"),
    [("dino_vits16", (64, 100), (4, 6)), ("dinov2_vits14", (70, 90), (5, 6))],
)
def test_vit_checkpoint_round_trip_and_forward(
    vit_checkpoints: dict[str, tuple[Path, VisionTransformer]],
    name: str,
    size: tuple[int, int],
    grid: tuple[int, int],
) -> None:
    path, src = vit_checkpoints[name]
    net = build_backbone(BackboneConfig(name=name, weights=str(path)))  # type: ignore[arg-type]
    assert isinstance(net, ViTBackbone)
    loaded = net.vit.state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in src.state_dict().items())
    out = net(torch.rand(2, 3, *size))
    assert out.shape == (2, 384, *grid) and net.output_size(*size) == grid
    assert net.stride == VIT_SPECS[name].patch
    # Dense features are the normalised last-layer patch tokens in raster order.
    x = torch.rand(1, 3, *size)
    with torch.no_grad():
        tokens = src(normalize(x, IMAGENET_MEAN, IMAGENET_STD))
    assert torch.allclose(net(x)[0, :, 1, 2], tokens[0, 1 + 1 * grid[1] + 2], atol=1e-5)


def test_random_init_vits8_without_weights() -> None:
    net = build_backbone(BackboneConfig(name="dino_vits8"), random_init=True)
    assert (net.feature_dim, net.stride) == (384, 8)
    assert net(torch.rand(1, 3, 48, 64)).shape == (1, 384, 6, 8)


def test_vit_checkpoint_errors(
    tmp_path: Path, vit_checkpoints: dict[str, tuple[Path, VisionTransformer]]
) -> None:
    missing = tmp_path / "none.pth"
    with pytest.raises(WeightsNotFoundError, match=r"none\.pth.*dino_deitsmall8_pretrain\.pth"):
        ViTBackbone("dino_vits8", missing)
    with pytest.raises(
        WeightsNotFoundError, match=r"needs backbone\.weights.*dinov2_vits14_pretrain"
    ):
        ViTBackbone("dinov2_vits14", None)
    good, src = vit_checkpoints["dino_vits16"]
    cut = tmp_path / "cut.pth"
    cut.write_bytes(good.read_bytes()[:1_000_000])
    with pytest.raises(CheckpointError, match=r"cut\.pth \(truncated or not a torch file\)"):
        ViTBackbone("dino_vits16", cut)
    state = src.state_dict()
    partial = {k: v for k, v in state.items() if not k.startswith("blocks.")}
    partial["blocks.0.attn.qkv.w"] = state["blocks.0.attn.qkv.weight"]
    torch.save(partial, tmp_path / "renamed.pth")
    with pytest.raises(
        CheckpointError,
        match=r"missing keys \['blocks\.0\.attn\.proj\.bias'.*"
        r"unexpected keys \['blocks\.0\.attn\.qkv\.w'\]",
    ):
        ViTBackbone("dino_vits16", tmp_path / "renamed.pth")
    # A DINO ViT-S/16 file given for ViT-S/8: patch and position shapes differ.
    with pytest.raises(CheckpointError, match=r"shape mismatches.*patch_embed\.proj\.weight"):
        ViTBackbone("dino_vits8", good)
    # DINOv2 expects layer scale and the mask token that a DINO file lacks.
    with pytest.raises(CheckpointError, match=r"missing keys \['blocks\.0\.ls1\.gamma'"):
        ViTBackbone("dinov2_vits14", good)
    torch.save({"teacher": {"x": 1}}, tmp_path / "wrapped.pth")
    with pytest.raises(CheckpointError, match=r"plain state dict.*\['teacher'\]"):
        ViTBackbone("dino_vits16", tmp_path / "wrapped.pth")


def test_pos_embed_interpolation() -> None:
    torch.manual_seed(0)
    pos = torch.randn(1, 1 + 14 * 14, 8)
    assert interpolate_pos_embed(pos, 14, 14) is pos
    out = interpolate_pos_embed(pos, 20, 9)
    assert out.shape == (1, 1 + 20 * 9, 8)
    assert torch.equal(out[:, 0], pos[:, 0])
    const = torch.ones(1, 1 + 14 * 14, 8) * torch.arange(8.0)
    assert torch.allclose(
        interpolate_pos_embed(const, 28, 28),
        torch.ones(1, 1 + 28 * 28, 8) * torch.arange(8.0),
        atol=1e-5,
    )


def test_attention_matches_the_explicit_formula() -> None:
    torch.manual_seed(0)
    attn = Attention(12, 3)
    x = torch.randn(2, 5, 12)
    q, k, v = attn.qkv(x).reshape(2, 5, 3, 3, 4).permute(2, 0, 3, 1, 4)
    w = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(4), dim=-1)
    expected = attn.proj((w @ v).transpose(1, 2).reshape(2, 5, 12))
    assert torch.allclose(attn(x), expected, atol=1e-5)


def test_dinov2_layer_scale_is_applied() -> None:
    net = VisionTransformer(VIT_SPECS["dinov2_vits14"])
    block = net.blocks[0]
    for ls in (block.ls1, block.ls2):
        ls.gamma.data.zero_()  # type: ignore[union-attr]
    x = torch.randn(1, 4, 384)
    assert torch.equal(block(x), x)


# ---------------------------------------------------------------- classical


def test_rgb_to_lab_matches_skimage() -> None:
    rgb = np.random.default_rng(0).random((5, 7, 3))
    ours = rgb_to_lab(torch.from_numpy(rgb).permute(2, 0, 1)[None])[0].permute(1, 2, 0).numpy()
    assert np.allclose(ours, skimage.color.rgb2lab(rgb), atol=0.02)


def test_classical_shapes_and_orientation() -> None:
    net = build_backbone(BackboneConfig(name="classical"))
    assert isinstance(net, ClassicalBackbone) and net.feature_dim == 54 and net.stride == 8
    assert net(torch.rand(2, 3, 50, 67)).shape == (2, 54, 7, 9)
    assert build_backbone(BackboneConfig(name="classical", feature_stride=4))(
        torch.rand(1, 3, 32, 32)
    ).shape == (1, 54, 8, 8)
    cols = torch.arange(64.0)
    vertical = ((cols // 4) % 2).view(1, 1, 1, 64).expand(1, 3, 64, 64).contiguous()
    horizontal = vertical.transpose(2, 3)
    hv = classical_features(vertical)[0, 6:14, 4, 4]  # fine orientation histogram (8 bins)
    hh = classical_features(horizontal)[0, 6:14, 4, 4]
    assert torch.allclose(hv[[0, 7]], torch.tensor([0.5, 0.5]), atol=0.02)  # x-gradients: 0 rad
    assert torch.allclose(hh[[3, 4]], torch.tensor([0.5, 0.5]), atol=0.02)  # y-gradients: pi/2
    flat = classical_features(torch.full((1, 3, 32, 32), 0.3))[0]
    assert torch.allclose(flat[3:27], torch.zeros(24, 4, 4), atol=1e-4)  # no spread, no texture


# ---------------------------------------------------------------- feature-study helpers


def test_path_trapezoid() -> None:
    m = path_trapezoid(100, 200)
    assert not m[:60].any() and m[60:].any()
    bottom = np.flatnonzero(m[-1])
    assert bottom.min() == pytest.approx(60, abs=1) and bottom.max() == pytest.approx(139, abs=1)
    assert m[61].sum() < m[99].sum()


def test_segment_means_and_labels() -> None:
    seg = np.array([[0, 0, 1, 1], [0, 0, 1, 1], [2, 2, 2, 2], [2, 2, 2, 2]])
    feats = torch.stack([torch.from_numpy(seg).float(), torch.arange(16.0).view(4, 4)])  # (2, 4, 4)
    means = segment_means(feats, seg, 3)
    assert np.allclose(means, [[0.0, 2.5], [1.0, 4.5], [2.0, 11.5]], atol=1e-6)
    constant = segment_means(torch.full((1, 2, 2), 7.0), seg, 3)  # up-sampled 2x2 -> 4x4
    assert np.allclose(constant, 7.0)
    with pytest.raises(InputError, match=r"segment labels must lie in \[0, 2\)"):
        segment_means(feats, seg, 2)
    trav = np.zeros((4, 4), bool)
    trav[2:, :1] = True
    path = np.zeros((4, 4), bool)
    path[2:, :2] = True
    valid = np.ones((4, 4), bool)
    assert np.allclose(segment_labels(seg, trav, valid, path, 4), [0.0, 0.0, 0.5, 0.0])


def test_soft_logreg_and_confidence() -> None:
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(2.0, 0.5, (40, 3)), rng.normal(-2.0, 0.5, (60, 3))])
    y = np.r_[np.full(40, 0.9), np.zeros(60)]
    model = fit_soft_logreg(x, y)
    assert model.predict_proba(np.array([[2.0, 2.0, 2.0], [-2.0, -2.0, -2.0]]))[
        :, 1
    ].round().tolist() == [1.0, 0.0]
    conf = positive_confidence(x, y, rank=1)
    assert conf[:40].mean() > 0.8 and conf[40:].mean() < 0.05


def test_feature_study_runs_on_rugd(shared_data: Path) -> None:
    results = run_study(
        shared_data / "rugd",
        [Variant("classical")],
        sizes=(224,),
        splits=("fixed",),
        objectives=("trav",),
        log=False,
    )
    assert len(results) == 1
    r = results[0]
    assert (r.variant, r.size, r.feature_dim, r.feature_map) == ("classical", 224, 54, (28, 28))
    assert 0.6 < r.auroc <= 1.0 and 0.0 < r.pixel_accuracy <= 1.0
    assert set(r.per_frame_accuracy) == {
        "park-2_02001",
        "trail-11_02001",
        "trail-3_02001",
        "trail-4_02001",
    }
    assert "classical" in format_table(results)


def test_backbone_base_is_abstract() -> None:
    with pytest.raises(TypeError):
        Backbone()  # type: ignore[abstract]
    assert isinstance(EfficientNetLiteBackbone("lite0", pretrained=False), Backbone)


# ---------------------------------------------------------------- EfficientNet-Lite1, -Lite2

ESPRESSO = 967


@pytest.fixture(scope="module")
def lite_nets(lite0: EfficientNetLite0) -> dict[str, EfficientNetLite]:
    nets: dict[str, EfficientNetLite] = {"lite0": lite0}
    for variant in ("lite1", "lite2"):
        net = EfficientNetLite(variant)
        load_lite_weights(net)  # the packaged ImageNet weights, strict=True
        nets[variant] = net.eval()
    return nets


@pytest.mark.parametrize(
    ("variant", "repeats", "channels"),
    [
        ("lite0", [1, 2, 2, 3, 3, 4, 1], [16, 24, 40, 80, 112, 192, 320]),
        ("lite1", [1, 3, 3, 4, 4, 5, 1], [16, 24, 40, 80, 112, 192, 320]),
        ("lite2", [1, 3, 3, 4, 4, 5, 1], [16, 24, 48, 88, 120, 208, 352]),
    ],
)
def test_lite_stage_tables(variant: str, repeats: list[int], channels: list[int]) -> None:
    stages = lite_stages(variant)  # type: ignore[arg-type]
    assert [s.repeats for s in stages] == repeats
    assert [s.out_ch for s in stages] == channels
    assert [s.in_ch for s in stages] == [32, *channels[:-1]]  # the stem stays at 32
    assert [stage_channels(i, variant) for i in range(1, 8)] == channels  # type: ignore[arg-type]
    strides = [stage_stride(i, variant) for i in range(1, 8)]  # type: ignore[arg-type]
    assert strides == [2, 4, 8, 16, 16, 32, 32]
    net = EfficientNetLite(variant)  # type: ignore[arg-type]
    assert len(net._blocks) == sum(repeats)
    assert net._conv_head.weight.shape == (1280, channels[-1], 1, 1)  # the head stays at 1280
    # the names from before the variants existed are Lite0
    assert lite_stages("lite0") == LITE0_STAGES and stage_channels(5) == 112
    assert EfficientNetLite0().variant == "lite0"


@pytest.mark.parametrize("variant", ["lite1", "lite2"])
def test_lite_architecture_reproduces_the_packaged_state_dict(variant: str) -> None:
    path = default_lite_weights(variant)  # type: ignore[arg-type]
    assert path.name == LITE_SPECS[variant].weight_file and path.is_file()  # type: ignore[index]
    state = torch.load(path, map_location="cpu", weights_only=True)
    net = EfficientNetLite(variant)  # type: ignore[arg-type]
    shapes = {k: v.shape for k, v in state.items()}
    assert {k: v.shape for k, v in net.state_dict().items()} == shapes
    load_lite_weights(net)
    assert all(torch.equal(v, state[k]) for k, v in net.state_dict().items())


def test_lite_variants_classify_imagenet_photos(lite_nets: dict[str, EfficientNetLite]) -> None:
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    top1: dict[str, set[int]] = {"chelsea": set(), "coffee": set()}
    for variant, net in lite_nets.items():
        res = LITE_SPECS[variant].resolution  # type: ignore[index]
        for name in top1:
            img = torch.from_numpy(getattr(skimage.data, name)()).permute(2, 0, 1)[None] / 255.0
            x = F.interpolate(img, size=(res, res), mode="bilinear", antialias=True)
            with torch.no_grad():
                logits = net((x - mean) / std)
            assert logits.shape == (1, 1000) and torch.isfinite(logits).all()
            top5 = logits.topk(5).indices[0].tolist()
            top1[name].add(top5[0])
            if name == "chelsea":
                assert top5[0] in CAT_CLASSES and sum(c in CAT_CLASSES for c in top5) >= 3, variant
            else:
                assert top5[0] == ESPRESSO, (variant, top5)
    assert all(len(classes) == 1 for classes in top1.values()), top1  # the variants agree


@pytest.mark.parametrize(
    ("name", "layers", "stride", "size", "expected"),
    [
        ("efficientnet_lite1", (3,), None, (100, 150), (40, 8, (13, 19))),
        ("efficientnet_lite1", (5,), None, (224, 224), (112, 16, (14, 14))),
        ("efficientnet_lite2", (3, 5), None, (100, 150), (168, 8, (13, 19))),
        ("efficientnet_lite2", (6, 7), None, (64, 96), (560, 32, (2, 3))),
        ("efficientnet_lite2", (2, 3, 5), 16, (70, 90), (192, 16, (5, 6))),
    ],
)
def test_lite_variant_backbone_shapes(
    name: str,
    layers: tuple[int, ...],
    stride: int | None,
    size: tuple[int, int],
    expected: tuple[int, int, tuple[int, int]],
) -> None:
    cfg = BackboneConfig(name=name, layers=layers, feature_stride=stride)  # type: ignore[arg-type]
    net = build_backbone(cfg, random_init=True)
    assert isinstance(net, EfficientNetLiteBackbone) and net.variant == name.split("_")[1]
    dim, s, hw = expected
    assert (net.feature_dim, net.stride, net.output_size(*size)) == (dim, s, hw)
    assert dim == sum(stage_channels(i, net.variant) for i in layers)
    assert math.ceil(size[0] / s) == hw[0] and math.ceil(size[1] / s) == hw[1]
    out = net(torch.rand(1, 3, *size))
    assert out.shape == (1, dim, *hw) and out.dtype == torch.float32
    assert len(net.net._blocks) == net.net.stage_ends[max(layers) - 1] + 1  # trunk only


@pytest.mark.parametrize("variant", ["lite1", "lite2"])
def test_lite_variant_edge_padding_removes_the_border_signature(variant: str) -> None:
    flat = torch.full((1, 3, 96, 96), 0.4)
    for padding, uniform in (("zeros", False), ("replicate", True), ("reflect", True)):
        f = EfficientNetLiteBackbone(variant, (3, 5), padding=padding).extract(flat)[0]  # type: ignore[arg-type]
        spread = (f - f[:, 3:4, 3:4]).abs().amax(dim=0)
        assert (spread.max().item() < 1e-4) is uniform, (variant, padding)


@pytest.mark.parametrize("variant", ["lite1", "lite2"])
def test_lite_variant_missing_weights_name_the_file(tmp_path: Path, variant: str) -> None:
    missing = tmp_path / "nope.pth"
    file = re.escape(LITE_SPECS[variant].weight_file)  # type: ignore[index]
    with pytest.raises(
        WeightsNotFoundError,
        match=rf"EfficientNet-{variant.capitalize()} weight file not found: .*nope\.pth; "
        rf".*'efficientnet-{variant}-pytorch-model' package \({file}\)",
    ):
        load_lite_weights(EfficientNetLite(variant), missing)  # type: ignore[arg-type]
    cfg = BackboneConfig(name=f"efficientnet_{variant}", weights=str(missing))  # type: ignore[arg-type]
    with pytest.raises(WeightsNotFoundError, match=r"nope\.pth"):
        build_backbone(cfg)


def test_lite_weights_of_another_variant_are_a_checkpoint_error() -> None:
    lite1 = default_lite_weights("lite1")
    with pytest.raises(
        CheckpointError,
        match=r"EfficientNet-Lite2 weights .*efficientnet-lite1-77cc7160\.pth do not match the "
        r"architecture \(the file looks like EfficientNet-Lite1 weights: use backbone\.name "
        r"'efficientnet_lite1'\): .*size mismatch",
    ) as err:
        load_lite_weights(EfficientNetLite("lite2"), lite1)
    assert len(str(err.value)) < 1500  # torch's report of 150 mismatches is cut short
    with pytest.raises(CheckpointError, match=r"looks like EfficientNet-Lite1"):
        build_backbone(BackboneConfig(name="efficientnet_lite2", weights=str(lite1)))
    with pytest.raises(CheckpointError, match=r"looks like EfficientNet-Lite0.*Missing key"):
        load_lite_weights(EfficientNetLite("lite1"), default_lite_weights("lite0"))
    with pytest.raises(ConfigError, match=r"one of \['lite0', 'lite1', 'lite2'\], got 'lite3'"):
        EfficientNetLite("lite3")  # type: ignore[arg-type]


def test_add_classical_appends_colour_and_texture_at_the_backbone_stride() -> None:
    cfg = BackboneConfig(name="efficientnet_lite0", layers=(5,), input_size=(70, 94))
    plain = build_backbone(cfg)
    both = build_backbone(BackboneConfig(**{**vars(cfg), "add_classical": True}))
    x = torch.rand(2, 3, 70, 94, generator=torch.Generator().manual_seed(0))
    f = both(x)
    assert both.feature_dim == plain.feature_dim + 54 and both.stride == plain.stride == 16
    assert f.shape == (2, plain.feature_dim + 54, 5, 6)
    torch.testing.assert_close(f[:, : plain.feature_dim], plain(x))
    torch.testing.assert_close(f[:, plain.feature_dim :], classical_features(x, 16))
    # a dark brown patch and a light brown one differ in the appended Lab means
    dark, light = torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 64)
    dark[:, 0], dark[:, 1], dark[:, 2] = 0.25, 0.15, 0.08
    light[:, 0], light[:, 1], light[:, 2] = 0.55, 0.42, 0.28
    lum = slice(plain.feature_dim, plain.feature_dim + 1)
    assert float((both(light)[:, lum] - both(dark)[:, lum]).mean()) > 0.2


def test_add_classical_refuses_a_backbone_with_another_grid() -> None:
    from wvn.features.backbones.classical import WithClassical
    from wvn.features.backbones.vit import ViTBackbone

    with pytest.raises(ConfigError, match="add_classical"):
        WithClassical(ViTBackbone("dino_vits16", None, False))
