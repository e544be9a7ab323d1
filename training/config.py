"""Typed training configs: the JSON files in training/configs/ read into dataclasses.

A config has the sections "model" (MotionCLRConfig, the network), "data", "train" and
"sampling", plus a "name". Every section is a dataclass whose fields are the keys it accepts;
an unknown key is an error naming the key and its section ("train.stpes"), because a misspelt
key used to be dropped silently and the run trained with the default in its place. Missing keys
take the defaults below, which are the values the trainer always used.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import types
import typing
from typing import Any


class ConfigError(ValueError):
    """A config that cannot be read: an unknown key, a wrong type or a wrong value."""


def _check_type(section: str, key: str, value: Any, annotation: Any) -> Any:
    """The value converted to the field's type, or ConfigError naming section.key."""
    where = f"{section}.{key}" if section else key
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _check_type(section, key, value, inner[0])
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config key '{where}' must be a number, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key '{where}' must be an integer, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{where}' must be a string, got {value!r}")
        return value
    if annotation is tuple or origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"config key '{where}' must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]):
            # a list of sections (data.sources): each one is read strictly, named by its position
            return tuple(strict_from_dict(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        return tuple(value)
    if origin is dict or annotation is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config key '{where}' must be an object, got {value!r}")
        return dict(value)
    if dataclasses.is_dataclass(annotation):
        return strict_from_dict(annotation, value, where)
    return value


def strict_from_dict(cls: type, d: Any, section: str = "") -> Any:
    """Builds dataclass `cls` from `d`, refusing keys it has no field for (the message names the
    key with its section) and values of the wrong type. Used for every config section and for the
    model and evaluator configs read back from exported files."""
    if d is None:
        d = {}
    if not isinstance(d, dict):
        raise ConfigError(f"config section '{section or cls.__name__}' must be an object, got {d!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = [k for k in d if k not in fields]
    if unknown:
        where = f"'{section}.{unknown[0]}'" if section else f"'{unknown[0]}'"
        raise ConfigError(
            f"unknown config key {where}" + (f" in section '{section}'" if section else "") +
            f"; known keys: {', '.join(sorted(fields))}"
        )  # fmt: skip
    return cls(**{k: _check_type(section, k, v, hints[k]) for k, v in d.items()})


@dataclasses.dataclass(frozen=True)
class BalanceConfig:
    """data.balance: group-balanced sampling (training/data/datasets.py, sampling_weights)."""

    power: float = 0.25
    fixed: dict = dataclasses.field(default_factory=dict)  # group -> fixed share of the batch


@dataclasses.dataclass(frozen=True)
class SourceConfig:
    """One entry of data.sources (data.kind "mixture"): a built dataset and its share of every batch."""

    root: str | None = None  # a built dataset folder; None: the Bandai cache (data.cache), built when needed
    share: float = 0.0  # the fraction of every batch drawn from this source
    name: str | None = None  # default: the index's "name", else the folder's name
    licence: str | None = None  # the data's licence (the model card names it); default: the index's
    balance: BalanceConfig | None = None  # group balance within this source (None: uniform over its motions)


@dataclasses.dataclass(frozen=True)
class DataConfig:
    kind: str = "bandai"  # "bandai" (the built dataset cache), "humanml3d" or "mixture" (data.sources)
    root: str | None = None  # a built dataset folder (bandai) or the HumanML3D folder
    cache: str = ".cache/dataset"  # where the bandai dataset is built when root is not given
    balance: BalanceConfig | None = None
    sources: tuple[SourceConfig, ...] = ()  # kind "mixture": the datasets and their shares (summing to 1)
    # A model file (.safetensors) or dataset folder whose mean/std normalise the data (a fine-tune
    # keeps its model's); default: the dataset's own (kind "mixture": the first source's)
    stats: str | None = None

    def __post_init__(self):
        if self.kind not in ("bandai", "humanml3d", "mixture"):
            raise ConfigError(f"config key 'data.kind' must be 'bandai', 'humanml3d' or 'mixture', got {self.kind!r}")
        if self.kind == "humanml3d" and not self.root:
            raise ConfigError("config key 'data.root' is required for data.kind 'humanml3d'")
        if self.kind != "mixture":
            if self.sources:
                raise ConfigError(f"config key 'data.sources' needs data.kind 'mixture', not {self.kind!r}")
            return
        if not self.sources:
            raise ConfigError("config key 'data.sources' must list at least one source for data.kind 'mixture'")
        if self.balance is not None:
            raise ConfigError("config key 'data.balance' is per source in a mixture: data.sources[i].balance")
        for i, s in enumerate(self.sources):
            if not 0.0 < s.share <= 1.0:
                raise ConfigError(f"config key 'data.sources[{i}].share' must be in (0, 1], got {s.share!r}")
        total = sum(s.share for s in self.sources)
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(f"config key 'data.sources' shares must sum to 1, got {total:.6g}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    steps: int = 20000  # the learning-rate schedule's length (--max-steps overrides it)
    batch_size: int = 64  # the global batch, whatever the number of processes
    lr: float = 2e-4
    warmup: int = 500
    weight_decay: float = 0.01
    ema_decay: float = 0.999
    grad_clip: float = 1.0
    max_frames: int | None = None  # crop length; None: the model's max_frames
    save_minutes: float = 5.0
    seed: int = 0
    micro_batches: int = 4
    foot_loss: float = 0.0  # weights of the geometric losses (training/losses.py)
    velocity_loss: float = 0.0
    # Keeping what a model already does while it learns more (a fine-tune): samples of the
    # `teacher_groups` also regress onto the teacher model's own x0 prediction for the same noisy
    # input, timestep and caption, with weight `teacher_loss`. The teacher is an exported model file.
    teacher: str | None = None
    teacher_loss: float = 0.0
    teacher_groups: tuple = ()
    # Groups whose samples regress onto the teacher's upper-body posture only (spine, neck, head,
    # arms: their root-relative positions and rotations, training/losses.py UPPER_BODY_FEATURES),
    # learning everything else from the data: standing clips, so a fine-tune that learns to stand
    # without drifting keeps the teacher's standing posture, the rest pose its erased and hidden
    # actions return to (docs/training.md, "An action adapter").
    teacher_pose_groups: tuple = ()
    # A second teacher for other groups: typically a fine-tune that already
    # does the rare actions, distilled into a grown model's adapter channels while the first
    # teacher keeps the base's actions (docs/training.md, "An action adapter").
    second_teacher: str | None = None
    second_teacher_groups: tuple = ()
    second_teacher_loss: float | None = None  # its weight; None: teacher_loss
    # Rows per micro-batch (of the teacher's groups) asked again with a random attention edit of
    # a span of their caption, in teacher and student alike (training/edit_distill.py).
    teacher_edits: int = 0
    # Parameters kept as they are (names starting with one of these, e.g. "embed_text",
    # "textTransEncoder" and "text_ln" for the whole text head): a fine-tune that must not move
    # what they compute, such as each word's condition tokens, which the attention edits act on.
    frozen: tuple = ()
    # Train only what a grown model added (model.ffn_mult wider than the --init-from file's):
    # every weight of the file stays exactly as it was (training/grow.py). For a model with an
    # action adapter (model.adapter_from) of the file's own width: only the adapter trains.
    new_only: bool = False


@dataclasses.dataclass(frozen=True)
class SamplingConfig:
    guidance: float | None = None  # written into the exported file as default_guidance


@dataclasses.dataclass(frozen=True)
class TrainingConfig:
    """One training config file."""

    name: str | None = None
    model: Any = None  # MotionCLRConfig (imported lazily: the model module imports this one)
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    sampling: SamplingConfig = dataclasses.field(default_factory=SamplingConfig)

    @classmethod
    def from_dict(cls, d: dict) -> TrainingConfig:
        from training.model.motionclr import MotionCLRConfig

        if not isinstance(d, dict):
            raise ConfigError(f"a training config must be a JSON object, got {type(d).__name__}")
        sections = {"name", "model", "data", "train", "sampling"}
        unknown = [k for k in d if k not in sections]
        if unknown:
            raise ConfigError(f"unknown config section '{unknown[0]}'; known sections: {', '.join(sorted(sections))}")
        name = d.get("name")
        if name is not None and not isinstance(name, str):
            raise ConfigError(f"config key 'name' must be a string, got {name!r}")
        return cls(
            name=name,
            model=strict_from_dict(MotionCLRConfig, d.get("model"), "model"),
            data=strict_from_dict(DataConfig, d.get("data"), "data"),
            train=strict_from_dict(TrainConfig, d.get("train"), "train"),
            sampling=strict_from_dict(SamplingConfig, d.get("sampling"), "sampling"),
        )

    def to_dict(self) -> dict:
        """Plain JSON-able dict (the checkpoint's train_config); None values are left out, so
        from_dict(to_dict()) gives the same config."""

        def plain(value):
            if dataclasses.is_dataclass(value):
                value = dataclasses.asdict(value)
            if isinstance(value, dict):
                return {k: plain(v) for k, v in value.items() if v is not None}
            if isinstance(value, tuple | list):
                return [plain(v) for v in value]
            return value

        out = {"name": self.name, "model": json.loads(self.model.to_json())}
        out |= {k: plain(getattr(self, k)) for k in ("data", "train", "sampling")}
        return {k: v for k, v in out.items() if v is not None}


def load_config(path: pathlib.Path | str) -> TrainingConfig:
    """Reads a config file; ConfigError (with the file's name) when it has an unknown key."""
    path = pathlib.Path(path)
    try:
        return TrainingConfig.from_dict(json.loads(path.read_text()))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
