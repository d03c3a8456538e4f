"""Finding and loading a study: the bundled study files (``pipeline/studies/``), a path, and
:func:`load_study` (read, override, validate)."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from pipeline.study.assemble import study_from_dict
from pipeline.study.overrides import apply_overrides
from pipeline.study.schema import ConfigError, Study


def _bundled_studies() -> Path:
    """The folder of the study files shipped as package data, ``pipeline/studies/``.

    Found through :mod:`importlib.resources`, so an editable install and an installed wheel
    read the same files.  A package imported from a zip file has no such folder: the name
    then resolves to nothing and a study is given by its path."""
    res = resources.files("pipeline").joinpath("studies")
    return res if isinstance(res, Path) else Path(str(res))


STUDIES_DIR = _bundled_studies()


#: the studies of the paper's Figs. 1-7 (``run paper``); ``run all`` adds ours beyond the paper
#: (robustness, nofly, discretization, fig7_converged, ...), which take hours on 2 cores
PAPER_STUDIES = tuple(f"fig{i}" for i in range(1, 8))


def find_study(name_or_path: str) -> Path:
    """Resolve the name of a bundled study (``pipeline/studies/NAME.toml``) or a path to a
    study file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file():
        if not p.is_file():
            raise ConfigError(f"{name_or_path}: no such study file")
        return p
    cand = STUDIES_DIR / f"{name_or_path}.toml"
    if cand.is_file():
        return cand
    known = sorted(x.stem for x in STUDIES_DIR.glob("*.toml"))
    raise ConfigError(f"unknown study {name_or_path!r}; studies: {', '.join(known) or '(none)'}")


def load_study(name_or_path: str, overrides: list[str] | None = None) -> Study:
    """Load, override and validate a study; raises :class:`ConfigError` on bad input."""
    path = find_study(name_or_path)
    src = str(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{src}: cannot read: {e}") from None
    except ValueError as e:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ConfigError(f"{src}: malformed TOML: {str(e).split(';')[0]}") from None
    except RecursionError:
        raise ConfigError(f"{src}: malformed TOML: arrays or tables nested too deeply") from None
    try:
        doc = apply_overrides(doc, overrides or [])
        return study_from_dict(doc, path.stem, src)
    except RecursionError:  # a --set value nested thousands deep; no study key is nested so
        raise ConfigError(
            f"{src}: a value is nested too deeply (arrays of arrays of ...); "
            f"no study key takes more than two levels"
        ) from None
