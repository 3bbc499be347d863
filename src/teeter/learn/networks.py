"""Image classifiers that map one picture of a tower to the logit of it falling.

The paper's networks (LeNet from scratch; AlexNet and VGG-16 fine-tuned from ImageNet), torchvision's
ResNet-18, and compact CNNs sized for a 2-core CPU (``towernet`` is the measured default: see
docs/learning.md and benchmarks/bench_models.py). Every model is wrapped in :class:`StabilityNet`,
which holds its own input normalisation, so a checkpoint alone is enough to predict.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from teeter.learn.trainconfig import DEFAULT_MODEL, MODEL_NAMES, SPECS, ModelError, ModelSpec, check_target

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PLAIN_MEAN = (0.5, 0.5, 0.5)
PLAIN_STD = (0.25, 0.25, 0.25)


def _check_name(name: str) -> ModelSpec:
    if name not in SPECS:
        raise ModelError(f"unknown model {name!r}; choose one of: {', '.join(MODEL_NAMES)}")
    return SPECS[name]


def _conv_block(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(True),
    ]


class FallDecoder(nn.Module):
    """A small U-Net-style decoder over towernet's features: the 1/8-size map, reduced and
    upsampled, meets the 1/4- and 1/2-size maps (skip connections) and ends in one fall logit per
    pixel at half the input size. About 18 k parameters and 7 M multiply-adds at 64 px."""

    def __init__(self, width: int) -> None:
        super().__init__()
        w = width
        self.reduce = nn.Conv2d(4 * w, 2 * w, 1)
        self.skip = nn.Conv2d(4 * w, 2 * w, 1)
        self.up_quarter = nn.Sequential(*_conv_block(2 * w, 2 * w))
        self.up_half = nn.Sequential(*_conv_block(2 * w, w))
        self.out = nn.Conv2d(w, 1, 1)

    def forward(self, half: torch.Tensor, quarter: torch.Tensor, eighth: torch.Tensor) -> torch.Tensor:
        up = nn.functional.interpolate
        d = up(self.reduce(eighth), size=quarter.shape[-2:], mode="bilinear", align_corners=False)
        d = self.up_quarter(d + self.skip(quarter))
        d = up(d, size=half.shape[-2:], mode="bilinear", align_corners=False)
        return self.out(self.up_half(d + half))


class TowerNet(nn.Module):
    """A compact CNN: a stride-2 stem, three conv stages, then average and max pooling.

    About 12 MFLOPs per 64 px image at width 16, so an epoch over 8000 pictures takes tens of CPU
    seconds. Max pooling keeps the strongest local evidence of an overhang wherever it is in the
    tower; average pooling keeps the overall shape. Works at any input size from 32 px up.
    With ``decoder`` it also has a :class:`FallDecoder` and ``forward(x, masks=True)`` returns
    (logit, fall logits per pixel at half size).
    """

    HALF, QUARTER = 5, 9
    """Where in ``features`` the 1/2- and 1/4-size maps come out (after their ReLUs)."""

    def __init__(self, width: int = 16, dropout: float = 0.1, decoder: bool = False) -> None:
        super().__init__()
        w = width
        block = _conv_block

        self.features = nn.Sequential(
            *block(3, w, stride=2),
            *block(w, 2 * w),
            nn.MaxPool2d(2),
            *block(2 * w, 4 * w),
            nn.MaxPool2d(2),
            *block(4 * w, 4 * w),
            *block(4 * w, 4 * w),
        )
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Linear(8 * w, 1))
        self.decoder = FallDecoder(w) if decoder else None

    def forward(self, x: torch.Tensor, masks: bool = False) -> Any:
        if not masks or self.decoder is None:
            f = self.features(x)
        else:
            taps = []
            f = x
            for k, layer in enumerate(self.features):
                f = layer(f)
                if k in (self.HALF, self.QUARTER):
                    taps.append(f)
        pooled = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=1)
        logit = self.head(pooled)
        if not masks or self.decoder is None:
            return logit
        return logit, self.decoder(*taps, f)


class LeNet(nn.Module):
    """LeNet-5 on colour input; an adaptive pool lets it take any size (LeNet saw 32 px digits)."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 6, 5),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(6, 16, 5),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.AdaptiveAvgPool2d(5),
        )
        self.classifier = nn.Sequential(
            nn.Flatten(),
            nn.Linear(16 * 25, 120),
            nn.ReLU(inplace=True),
            nn.Linear(120, 84),
            nn.ReLU(inplace=True),
            nn.Linear(84, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.classifier(self.features(x))


class StabilityNet(nn.Module):
    """A body network plus its input normalisation: uint8 or [0, 1] images in, logit of falling out.

    ``target`` says what it was trained to answer (:data:`teeter.learn.trainconfig.TARGETS`). A model
    with a fall mask (``mask`` or ``both``) gives, from ``forward(x, masks=True)``, (logit, fall
    logits per pixel at the input's size); a ``mask``-only model's logit is the largest of its
    pixel logits (a tower falls when any of it is seen to fall), since its label head is never
    trained.
    """

    def __init__(
        self, body: nn.Module, mean: tuple[float, ...], std: tuple[float, ...], target: str = "label"
    ) -> None:
        super().__init__()
        self.body = body
        self.target = target
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1))

    @property
    def has_masks(self) -> bool:
        return self.target != "label"

    def forward(self, x: torch.Tensor, masks: bool = False) -> Any:
        if x.dtype == torch.uint8:
            x = x.float() / 255.0
        x = (x - self.mean) / self.std
        if not self.has_masks:
            if masks:
                raise ModelError("this model was trained on the fall label only; it gives no fall masks")
            return self.body(x).squeeze(1)
        # the decoder runs even when only the logit is asked for, so that recomputing the
        # batch-norm statistics with a plain forward pass (trainloop.recalibrate_batchnorm) sets its too
        logit, pixels = self.body(x, masks=True)
        pixels = nn.functional.interpolate(pixels, size=x.shape[-2:], mode="bilinear", align_corners=False)
        pixels = pixels.squeeze(1)
        if self.target == "mask":
            logit = pixels.flatten(1).amax(dim=1, keepdim=True)
        return (logit.squeeze(1), pixels) if masks else logit.squeeze(1)

    @torch.no_grad()
    def p_fall(self, x: torch.Tensor) -> torch.Tensor:
        """Probability that each tower falls."""
        return torch.sigmoid(self.forward(x).float())

    @torch.no_grad()
    def fall_map(self, x: torch.Tensor) -> torch.Tensor:
        """Probability that each pixel belongs to a block that falls (N x H x W, the input's size)."""
        return torch.sigmoid(self.forward(x, masks=True)[1].float())


def weights_file(name: str) -> Path:
    """Where torchvision keeps (or would download) the ImageNet weights of a model."""
    from torchvision.models import get_model_weights

    url = get_model_weights(SPECS[name].torchvision_name).DEFAULT.url
    return Path(torch.hub.get_dir()) / "checkpoints" / Path(url).name


def check_pretrained(name: str, pretrained: bool | str) -> Path | None:
    """Where model ``name`` takes its ``pretrained`` weights from (None: from scratch), checked
    before any work: ModelError for a model without ImageNet weights or a weights file not there."""
    spec = _check_name(name)
    if not pretrained:
        return None
    if spec.family != "torchvision":
        imagenet = ", ".join(n for n, s in SPECS.items() if s.family == "torchvision")
        raise ModelError(f"{name} has no ImageNet weights; `pretrained` works with {imagenet}")
    path = Path(pretrained) if isinstance(pretrained, str) and pretrained not in ("", "imagenet") else None
    if path is None:
        path = weights_file(name)
        if not path.exists():
            raise ModelError(
                f"no ImageNet weights for {name} at {path} and no network here to fetch them; copy "
                f"{path.name} (from {_weights_url(name)}) there, or pass `pretrained=FILE`"
            )
    elif not path.is_file():
        raise ModelError(
            f"`pretrained` file {path} does not exist; give a torchvision {name} state_dict (.pth)"
        )
    return path


def _load_imagenet(name: str, model: nn.Module, pretrained: str | bool) -> str:
    """Load ImageNet weights into a torchvision model with its 1000-class head; return where from."""
    path = check_pretrained(name, pretrained)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise ModelError(f"cannot read weights {path}: {type(e).__name__}") from None
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as e:
        first = str(e).strip().splitlines()[0][:160]
        raise ModelError(f"{path} does not hold {name} ImageNet weights ({first})") from None
    return str(path)


def _weights_url(name: str) -> str:
    from torchvision.models import get_model_weights

    return get_model_weights(SPECS[name].torchvision_name).DEFAULT.url


def _replace_head(name: str, model: nn.Module) -> None:
    """Swap the 1000-class ImageNet head for one logit (falls / stays)."""
    if name in ("alexnet", "vgg16"):
        model.classifier[6] = nn.Linear(model.classifier[6].in_features, 1)
    elif name == "resnet18":
        model.fc = nn.Linear(model.fc.in_features, 1)
    elif name == "mobilenet_v3_small":
        model.classifier[3] = nn.Linear(model.classifier[3].in_features, 1)
    else:  # pragma: no cover - SPECS and this function list the same models
        raise ModelError(f"no head rule for {name}")


def build_model(
    name: str = DEFAULT_MODEL, pretrained: bool | str = False, target: str = "label"
) -> tuple[StabilityNet, dict[str, Any]]:
    """A fresh model and a record of how it was made (name, pretrained or not, weights source,
    and, for a model with a fall mask, its ``target``).

    ``pretrained`` is False (train from scratch, the default), True (ImageNet weights from the torch
    cache) or a path to a torchvision state_dict file. ``target`` is one of
    :data:`teeter.learn.trainconfig.TARGETS`; a fall mask needs a towernet (the decoder reads its
    feature maps).
    """
    spec = _check_name(name)
    check_target(name, target)
    info: dict[str, Any] = {"model": name, "pretrained": bool(pretrained), "weights": None}
    if target != "label":
        info["target"] = target
    if spec.family != "torchvision":
        check_pretrained(name, pretrained)
        width = {"towernet": 16, "towernet-s": 8, "towernet-l": 32}.get(name)
        decoder = target != "label"
        body: nn.Module = LeNet() if name == "lenet" else TowerNet(width=width or 16, decoder=decoder)
        mean, std = PLAIN_MEAN, PLAIN_STD
    else:
        import torchvision

        body = torchvision.models.get_model(spec.torchvision_name, weights=None)
        if pretrained:
            info["weights"] = _load_imagenet(name, body, pretrained)
        _replace_head(name, body)
        mean, std = IMAGENET_MEAN, IMAGENET_STD
    info["parameters"] = sum(p.numel() for p in body.parameters())
    return StabilityNet(body, mean, std, target), info


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
