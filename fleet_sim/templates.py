"""Scenario templates: the example scenarios shipped with the package.

The example files of the source tree's ``scenarios/`` folder are installed as the
package data of ``fleet_sim.scenarios`` and read with :mod:`importlib.resources`
(from a source checkout that was not installed, straight from ``scenarios/``).
``fleet-sim init [TEMPLATE] [FILE]`` writes one of them, comments included; a
template's name is its file name without ``.toml`` and its description the first
sentence of its leading comment.

A sweep template names its base scenario (``base = "fleet-10.toml"``, relative to
the sweep file); writing it also writes that scenario next to it, under its own
name, so the sweep runs where it was written.
"""

from __future__ import annotations

import difflib
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .errors import InputError

__all__ = ["DEFAULT_TEMPLATE", "Template", "list_templates", "template", "template_text", "write_template"]

DEFAULT_TEMPLATE = "fleet-10"
"""The template ``fleet-sim init`` writes when none is named."""

_PACKAGE = "fleet_sim.scenarios"


@dataclass(frozen=True)
class Template:
    """One template.

    Attributes
    ----------
    name : str
        Its name, the file name without ``.toml`` (e.g. ``fleet-10``).
    description : str
        The first sentence of the file's leading comment.
    kind : str
        ``"scenario"`` or ``"sweep"``.
    base : str or None
        A sweep's base scenario file (relative to the sweep file); ``None`` for a scenario.
    """

    name: str
    description: str
    kind: str
    base: str | None


def _folder():
    """The folder of the template files: the installed package data, or ``scenarios/``
    of a source checkout run without installing."""
    try:
        folder = resources.files(_PACKAGE)
        if any(f.name.endswith(".toml") for f in folder.iterdir()):
            return folder
    except (ModuleNotFoundError, FileNotFoundError, NotADirectoryError):
        pass
    return Path(__file__).resolve().parents[1] / "scenarios"


def _files() -> dict:
    return {f.name[:-5]: f for f in sorted(_folder().iterdir(), key=lambda f: f.name) if f.name.endswith(".toml")}


def _description(text: str) -> str:
    """First sentence of the leading comment block of a TOML text."""
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    comment = " ".join(lines).strip()
    match = re.match(r"(.+?\.)(\s|$)", comment)
    return match.group(1) if match else comment


def _template(name: str, file) -> Template:
    text = file.read_text(encoding="utf-8")
    base = tomllib.loads(text).get("base")
    return Template(name, _description(text), "sweep" if base is not None else "scenario", base)


def list_templates() -> list[Template]:
    """Every template, by name.

    Returns
    -------
    list of Template
    """
    return [_template(name, file) for name, file in _files().items()]


def template(name: str) -> Template:
    """The template called ``name`` (``.toml`` optional).

    Raises
    ------
    InputError
        No such template (the message names the nearest ones).
    """
    return _template(*_resolve(name))


def _resolve(name: str):
    """The template file called ``name`` (``.toml`` optional); an unknown name is an
    :class:`InputError` with the nearest names."""
    files = _files()
    key = name[:-5] if name.endswith(".toml") else name
    if key in files:
        return key, files[key]
    close = difflib.get_close_matches(key, list(files), n=2, cutoff=0.5)
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    raise InputError(f"unknown template {name!r}{hint}; `fleet-sim init --list` lists them")


def template_text(name: str) -> str:
    """The text of template ``name`` (a TOML file, comments included)."""
    return _resolve(name)[1].read_text(encoding="utf-8")


def write_template(name: str = DEFAULT_TEMPLATE, path: str | Path | None = None, *,
                   force: bool = False) -> list[Path]:
    """Write template ``name`` to ``path``, and a sweep's base scenario next to it.

    Parameters
    ----------
    name : str, optional
        Template name (see :func:`list_templates`).
    path : str or Path, optional
        File to write; a folder means ``NAME.toml`` in it. Default ``NAME.toml`` in
        the current folder.
    force : bool, optional
        Overwrite existing files. Without it an existing file is left alone and is an
        error (a sweep's base scenario that already holds the template's text is
        simply kept).

    Returns
    -------
    list of Path
        The files written, the template first.

    Raises
    ------
    InputError
        Unknown template, or a file that exists (without ``force``).
    """
    key, file = _resolve(name)
    target = Path(path) if path is not None else Path(f"{key}.toml")
    if target.is_dir():
        target = target / f"{key}.toml"
    text = file.read_text(encoding="utf-8")
    writes = [(target, text)]
    base = tomllib.loads(text).get("base")
    if base is not None:
        _, base_file = _resolve(Path(base).name)
        base_text = base_file.read_text(encoding="utf-8")
        base_target = target.parent / base
        if base_target.resolve() == target.resolve():
            raise InputError(f"a sweep cannot be written over its own base scenario {base!r}; name the "
                             "sweep file otherwise", file=str(target))
        same = base_target.is_file() and base_target.read_text(encoding="utf-8") == base_text
        if not same:
            writes.append((base_target, base_text))
    for out, _ in writes:
        if out.exists() and not force:
            raise InputError("exists; add --force to overwrite it", file=str(out))
    for out, content in writes:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(content, encoding="utf-8")
    return [out for out, _ in writes]
