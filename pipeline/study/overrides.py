"""``--set KEY=VALUE`` (VALUE in TOML syntax) applied to a parsed study document."""

from __future__ import annotations

import tomllib

from pipeline.study.schema import ConfigError


def _parse_value(text: str, key: str):
    """The one TOML value of ``--set KEY=TEXT``; anything after it (a second line, a second
    key) is an error, not silently dropped."""
    try:
        parsed = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        # a bare word is taken as a string: --set scenario.E_C2=exact
        if text and all(c.isalnum() or c in "_-." for c in text):
            return text
        raise ConfigError(f"--set {key}={text!r}: the value is not valid TOML") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise ConfigError(
            f"--set {key}=...: the value is not usable ({str(e).split(';')[0]})"
        ) from None
    if set(parsed) != {"v"}:
        raise ConfigError(
            f"--set {key}={text!r}: expected one TOML value, but there is more "
            f"after it (one --set per key)"
        )
    return parsed["v"]


def apply_overrides(doc: dict, overrides: list[str]) -> dict:
    """Apply ``--set KEY=VALUE`` (VALUE in TOML syntax) to a parsed study document.

    A table value merges key by key into the study's table of that name
    (``--set 'scenario={M=100}'`` changes M only); every key is validated as usual."""
    doc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in doc.items()}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. scenario.P_c=0.05")
        key, text = item.split("=", 1)
        key = key.strip()
        value = _parse_value(text.strip(), key)
        parts = key.split(".")
        if len(parts) == 1:
            if isinstance(value, dict) and isinstance(doc.get(parts[0]), dict):
                doc[parts[0]].update(value)
            else:
                doc[parts[0]] = value
        elif len(parts) == 2:
            doc.setdefault(parts[0], {})
            if not isinstance(doc[parts[0]], dict):
                raise ConfigError(f"--set {key}: {parts[0]!r} is not a table")
            doc[parts[0]][parts[1]] = value
        elif len(parts) == 3 and parts[0] == "sweep":  # sweep.solver.N_headroom=[0, 1]
            doc.setdefault("sweep", {})
            if not isinstance(doc["sweep"], dict):
                raise ConfigError(f"--set {key}: 'sweep' is not a table")
            sec = doc["sweep"].setdefault(parts[1], {})
            if not isinstance(sec, dict):
                raise ConfigError(f"--set {key}: 'sweep.{parts[1]}' is not a table")
            sec[parts[2]] = value
        else:
            raise ConfigError(
                f"--set {key}: keys have at most one dot (section.key), or two "
                f"for a sweep axis (sweep.solver.KEY, sweep.scenario.KEY)"
            )
    return doc
