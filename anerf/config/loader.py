"""Configs from names and plain data: presets, ``config.json``, ``--set KEY=VALUE``; the old names.

Old names live here only: the loader resolves them, so a ``config.json`` written under one loads
(and compares, when a run resumes) as the new name, and no other module knows them.

* :data:`MODEL_ALIASES` -- ``"anerf"``, the name the GRAF-like MLP generator had, is ``"mlp"``;
* :data:`PRESET_ALIASES` -- ``"chairs-tiny-silhouette"``, the name ``chairs-tiny`` had while it was
  screened, is ``"chairs-tiny"`` (not listed among the presets, still accepted by ``--preset``).

A setting a ``config.json`` lacks was added after the file was written; it reads as the run ran:
a setting's default is the behaviour from before the setting existed (``grid.encoding``: ``"hash"``;
``triplane.bounded_planes``: off), and a section's missing keys take the config's own default section.
The one exception is ``anerf fit``'s top level, whose missing keys take the run's preset's value: those
settings replaced behaviour keyed on the preset's name (``adam_eps``: 1e-15 for ``fast`` and ``grid``).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

from anerf.config.fit import FIT_SECTIONS, FitConfig, fit_config_of
from anerf.config.fit_presets import FIT_PRESETS
from anerf.config.gan import GanConfig, gan_config_of, section_types
from anerf.config.gan_presets import GAN_PRESETS

__all__ = ["MODEL_ALIASES", "PRESET_ALIASES", "canonical_model", "canonical_preset", "fit_preset", "gan_preset",
           "config_from_dict", "gan_config_from_dict", "apply_overrides"]

MODEL_ALIASES = {"anerf": "mlp"}
PRESET_ALIASES = {"chairs-tiny-silhouette": "chairs-tiny"}


def canonical_model(name: str) -> str:
    """The registered name of the model once called ``name`` (``name`` itself when it has no other)."""
    return MODEL_ALIASES.get(name, name)


def canonical_preset(name: str) -> str:
    return PRESET_ALIASES.get(name, name)


def _merged(base: dict[str, Any], update: dict[str, Any], sections) -> dict[str, Any]:
    """``base`` with ``update`` on top; the keys named in ``sections`` merge key by key."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if key in sections and isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **copy.deepcopy(value)}
        else:
            out[key] = copy.deepcopy(value)
    return out


def _gan_sections() -> set[str]:
    return {"field", *section_types()}


def fit_preset(name: str) -> FitConfig:
    if name not in FIT_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(FIT_PRESETS)}")
    return fit_config_of(_merged(FitConfig().to_dict(), {**FIT_PRESETS[name], "preset": name}, FIT_SECTIONS))


def gan_preset(name: str) -> GanConfig:
    """The preset ``name`` (an old name of one too: :data:`PRESET_ALIASES`)."""
    name = canonical_preset(name)
    if name not in GAN_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(GAN_PRESETS)}")
    return gan_config_of(_merged(GanConfig().to_dict(), {**GAN_PRESETS[name], "preset": name}, _gan_sections()))


def config_from_dict(d: dict[str, Any]) -> FitConfig:
    """Rebuild a :class:`FitConfig` from :meth:`FitConfig.to_dict` output (``config.json``).

    A top-level setting the dict lacks takes the value of the dict's ``preset``, so an older run reads back
    as it ran (``adam_eps``: 1e-15 for ``fast``); a section's missing keys take the section's defaults."""
    d = dict(d)
    if d.get("preset") in FIT_PRESETS:
        named = fit_preset(d["preset"]).to_dict()
        d = {**{k: v for k, v in named.items() if k not in FIT_SECTIONS}, **d}
    return fit_config_of(d)


def gan_config_from_dict(d: dict[str, Any]) -> GanConfig:
    """Rebuild a :class:`GanConfig` from :meth:`GanConfig.to_dict` output (``config.json``), old names
    resolved; a setting the dict lacks (top level or in a section) takes GanConfig's default."""
    d = dict(d)
    if "model" in d:
        d["model"] = canonical_model(d["model"])
    if "preset" in d:
        d["preset"] = canonical_preset(d["preset"])
    defaults = GanConfig().to_dict()
    for key in _gan_sections():
        if isinstance(d.get(key, {}), dict):
            d[key] = {**defaults[key], **d.get(key, {})}
    return gan_config_of(d)


def _parse_value(text: str, current: Any) -> Any:
    low = text.strip().lower()
    # "null" is always None; "none" too, except for a setting whose value is a word, where "none" is
    # one of the words (disc_norm=none: no normalisation)
    if low == "null" or (low == "none" and not isinstance(current, str)):
        return None
    if isinstance(current, bool) or low in ("true", "false"):
        if low not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
            raise ValueError(f"expected a boolean, got {text!r}")
        return low in ("true", "1", "yes", "on")
    if isinstance(current, (tuple, list)):
        return tuple(_parse_value(p, current[0] if current else 0.0) for p in text.split(","))
    for kind in (int, float):
        # "auto": a number or the word (finest_resolution, occupancy.resolution, pos_bands)
        if isinstance(current, kind) or current is None or current == "auto":
            try:
                return kind(text)
            except ValueError:
                continue
    return text


def apply_overrides(config: Any, overrides: list[str]) -> Any:
    """Set ``section.key=value`` strings on a config dataclass in place (``anerf train --set``).

    Values are parsed after the current value's type (bool, int, float, tuple as ``a,b``; ``null`` for
    None, and ``none`` too unless the current value is a string such as ``disc_norm``).

    Raises:
        ValueError: naming the override whose key is unknown or whose value does not parse.
    """
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. triplane.solid_start=false")
        key, text = item.split("=", 1)
        target, parts = config, key.strip().split(".")
        for part in parts[:-1]:
            if not dataclasses.is_dataclass(target) or not hasattr(target, part):
                raise ValueError(f"--set {item!r}: unknown section {part!r}")
            target = getattr(target, part)
        name = parts[-1]
        if not dataclasses.is_dataclass(target) or name not in {f.name for f in dataclasses.fields(target)
                                                                if f.metadata.get("setting", True)}:
            raise ValueError(f"--set {item!r}: unknown key {key!r}")
        try:
            setattr(target, name, _parse_value(text, getattr(target, name)))
        except ValueError as exc:
            raise ValueError(f"--set {item!r}: {exc}") from None
    return config
