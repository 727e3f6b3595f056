"""``--config FILE`` for ``anerf fit`` and ``anerf train``: a YAML or JSON file with the keys of ``config.json``.

The file is either a run's whole ``config.json`` (its ``"config"`` section is used, and its
``"kind"`` must match the command) or just that section, complete or partial: sections such as
``field:`` or ``triplane:`` may list only the keys they change. The order, later winning::

    preset (--preset, else the file's "preset", else the command's default) < FILE < --set < flags

so ``anerf train DATA --config runs/a/config.json --out runs/b`` repeats run ``a`` and
``--config base.yaml --iters 500`` changes one number. Unknown keys are refused, naming the key.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

__all__ = ["read_config_file", "merge_config_file"]


def read_config_file(path: str | Path, kind: str) -> dict[str, Any]:
    """The config section of ``path`` (``.yaml`` / ``.yml`` / ``.json``; other names: JSON, then YAML).

    Args:
        path: the file.
        kind: ``"fit"`` or ``"gan"``, the ``config.json`` kind the command writes.

    Raises:
        ValueError: unreadable, not a mapping, or a ``config.json`` of the other command.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"--config {path}: cannot read ({exc.strerror or exc})") from None
    data: Any
    if path.suffix.lower() in (".yaml", ".yml"):
        data = _yaml(text, path)
    else:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            if path.suffix.lower() == ".json":
                raise ValueError(f"--config {path}: not valid JSON ({exc})") from None
            data = _yaml(text, path)
    if not isinstance(data, dict):
        raise ValueError(f"--config {path}: expected a mapping of config keys, got {type(data).__name__}")
    if "config" in data and isinstance(data["config"], dict):  # a run's whole config.json
        if data.get("kind") not in (None, kind):
            other = {"fit": "anerf fit", "gan": "anerf train"}.get(data.get("kind"), repr(data.get("kind")))
            raise ValueError(f"--config {path}: a config.json of {other}, not of this command")
        data = data["config"]
    return data


def _yaml(text: str, path: Path) -> Any:
    """The YAML of ``text`` without anchors and aliases: ``safe_load`` expands each alias in full, so a
    few lines of nested aliases (a "billion laughs") build gigabytes; a config file has no use for them."""
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                line = event.start_mark.line + 1
                raise ValueError(f"--config {path}: line {line}: YAML anchors and aliases (&name, *name) are not "
                                 "allowed in a config file; write the values out")
            return super().compose_node(parent, index)

    try:
        return yaml.load(text, Loader=NoAliasLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        raise ValueError(f"--config {path}: not valid YAML ({_shorten(str(exc), 400)})") from None


def _shorten(text: str, limit: int = 80) -> str:
    """``text`` cut to ``limit`` characters: an error message must not print a huge value whole."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _deep_merge(base: dict[str, Any], update: dict[str, Any], where: str = "") -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        name = f"{where}{key}"
        if key not in base:
            raise ValueError(f"unknown key {_shorten(repr(name))}")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ValueError(f"{name!r} is a section: expected a mapping, got {_shorten(repr(value))}")
            out[key] = _deep_merge(base[key], value, f"{name}.")
        else:
            out[key] = value
    return out


def merge_config_file(config: Any, file_config: dict[str, Any], from_dict: Callable[[dict[str, Any]], Any],
                      path: str | Path) -> Any:
    """``config`` (a preset) with the file's keys on top, rebuilt (and checked) by ``from_dict``."""
    try:
        merged = _deep_merge(config.to_dict(), file_config)
        return from_dict(merged)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--config {path}: {exc}") from None
