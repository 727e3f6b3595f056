"""Checks of config values, shared by the schemas and the generators' own config sections.

Each raises ``ValueError`` naming the setting (``GanConfig.patch_size: ...``) and the value it got.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

__all__ = ["DENSITY_ACTIVATIONS", "check_budget", "check_int", "check_betas", "check_nonnegative", "check_positive",
           "check_choice", "check_band", "check_auto_bool", "check_power_of_two", "check_fraction",
           "check_setting_types", "check_seed", "settings_from_saved", "DISC_AUGMENTATIONS", "parse_augment_policy"]

DENSITY_ACTIVATIONS = ("softplus", "trunc_exp")
#: the DiffAugment transformations of D's inputs a policy may name (anerf.models.gan.augment)
DISC_AUGMENTATIONS = ("translation", "cutout")
#: the longest time budget (minutes): a century
MAX_MINUTES = 100 * 365.25 * 24 * 60


def parse_augment_policy(policy: Any, where: str = "disc_augment") -> tuple[str, ...]:
    """``"translation,cutout"`` -> ``("translation", "cutout")``; ``""``: none.

    Raises:
        ValueError: naming ``where`` and the entry that is not one of :data:`DISC_AUGMENTATIONS`.
    """
    if not isinstance(policy, str):
        raise ValueError(f"{where}: expected a comma-separated string such as 'translation,cutout', got {policy!r}")
    names = tuple(p.strip() for p in policy.split(",") if p.strip())
    unknown = [n for n in names if n not in DISC_AUGMENTATIONS]
    if unknown:
        raise ValueError(f"{where}: unknown augmentation {unknown[0]!r} (choose from {', '.join(DISC_AUGMENTATIONS)})")
    return names


def check_budget(where: str, iters: int | None, minutes: float | None, min_iters: int = 0) -> None:
    """An iteration bound (``>= min_iters``; 0: a run that only writes its initial state), a time budget, or both."""
    if iters is None and minutes is None:
        raise ValueError(f"{where}.iters: None (no iteration bound) needs a time budget ({where}.minutes); "
                         "with neither the run would never end")
    if iters is not None:
        check_int(f"{where}.iters", iters, minimum=min_iters)
    if minutes is not None and not minutes > 0:
        raise ValueError(f"{where}.minutes: must be > 0, got {minutes}")
    if minutes is not None and math.isfinite(minutes) and minutes > MAX_MINUTES:  # turned into step counts
        raise ValueError(f"{where}.minutes: must be at most {MAX_MINUTES:g} (a century), got {minutes}")


def check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {_short(value)}")


def check_betas(name: str, value: Any) -> None:
    if len(value) != 2 or not all(0.0 <= b < 1.0 for b in value):
        raise ValueError(f"{name}: need two numbers in [0, 1), got {_short(value)}")


def check_nonnegative(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
        raise ValueError(f"{name}: must be a number >= 0, got {_short(value)}")


def check_positive(name: str, value: Any, finite: bool = False) -> None:
    if (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0
            or (finite and not math.isfinite(value))):
        raise ValueError(f"{name}: must be a {'finite ' if finite else ''}number > 0, got {_short(value)}")


def check_fraction(name: str, value: Any) -> None:
    """``None`` or a number in ``[0, 1]``."""
    if value is not None and not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: must lie in [0, 1], got {value}")


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name}: must be one of {', '.join(map(repr, choices))}, got {_short(value)}")


def check_band(name: str, value: Any) -> None:
    if value != "auto":
        check_int(name, value, minimum=0)


def check_auto_bool(name: str, value: Any) -> None:
    if value != "auto" and not isinstance(value, bool):
        raise ValueError(f"{name}: must be true, false or 'auto', got {_short(value)}")


def check_power_of_two(name: str, value: Any, minimum: int) -> None:
    check_int(name, value, minimum=minimum)
    if value & (value - 1):
        raise ValueError(f"{name}: must be a power of two >= {minimum}, got {value}")


def check_seed(name: str, value: Any) -> None:
    """A random seed torch accepts (``torch.manual_seed``: a 64-bit integer)."""
    check_int(name, value, minimum=-(2 ** 63))
    if value >= 2 ** 64:
        raise ValueError(f"{name}: must be an integer below 2**64, got {value}")


def settings_from_saved(cls: type, saved: dict[str, Any], what: str = "derived settings") -> Any:
    """The dataclass ``cls`` from a saved dict (a run's ``derived``): ``ValueError`` naming the unknown keys
    and the required fields it lacks; fields with defaults may be missing (a run saved before they existed)."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(saved) - names
    if unknown:
        raise ValueError(f"{what} have unknown keys: {sorted(unknown)}")
    missing = {f.name for f in dataclasses.fields(cls)
               if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING} - set(saved)
    if missing:
        raise ValueError(f"{what} lack {sorted(missing)}")
    return cls(**saved)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_setting_types(where: str, config: Any, finite: bool = False) -> None:
    """Every setting of the dataclass ``config`` (and of its nested sections) of its declared type, and
    with ``finite`` every number finite: a ``NaN`` learning rate trains NaN weights, a string width fails
    deep in torch. A ``validate`` checks the types first (its own checks compare numbers) and the
    finiteness last (its own checks name the bounds they know).

    The declared type is read from the field's annotation (``float | None``, ``int | str``,
    ``tuple[float, ...]``); a word where a word is allowed (``"auto"``) is left to the setting's own check.
    Fields with ``metadata={"setting": False}`` are skipped; a ``dict`` of sections (``GanConfig.sections``)
    is walked too.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        name = f"{where}.{f.name}"
        if not f.metadata.get("setting", True):
            if isinstance(value, dict):
                for key, section in value.items():
                    if dataclasses.is_dataclass(section):
                        check_setting_types(f"{where}.{key}", section, finite)
            continue
        if dataclasses.is_dataclass(value):
            check_setting_types(name, value, finite)
            continue
        _check_value(name, value, str(f.type).replace("typing.", ""), finite)


def _check_value(name: str, value: Any, declared: str, finite: bool) -> None:
    if declared.startswith(("tuple[", "list[")):
        inner = declared[declared.index("[") + 1:-1].split(",")[0].strip()
        if not isinstance(value, (tuple, list)):
            raise ValueError(f"{name}: expected a list of {inner} values, got {_short(value)}")
        for i, item in enumerate(value):
            _check_value(f"{name}[{i}]", item, inner, finite)
        return
    kinds = {k.strip() for k in declared.split("|")}
    if (value is None and "None" in kinds) or (isinstance(value, str) and "str" in kinds):
        return
    if "float" in kinds:
        if not _is_number(value) or (finite and not math.isfinite(value)):
            what = "a number or None (not NaN or infinite)" if "None" in kinds else "a finite number"
            raise ValueError(f"{name}: must be {what}, got {_short(value)}")
    elif "int" in kinds:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ValueError(f"{name}: must be an integer, got {_short(value)}")
    elif "bool" in kinds:
        if not isinstance(value, bool):
            raise ValueError(f"{name}: must be true or false, got {_short(value)}")
    elif "str" in kinds and not isinstance(value, str):
        raise ValueError(f"{name}: must be a word (a string), got {_short(value)}")


def _short(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (a message must not print a huge value whole)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"
