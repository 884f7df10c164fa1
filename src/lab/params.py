"""Typed stage configs built from ``params.yaml``: the one place values live.

Each stage module declares the *schema* of its ``params.yaml`` section as a dataclass whose
fields have types and no defaults (OmegaConf's ``MISSING``); :func:`load_config` validates a
section against it, so a missing key, an unknown key or a value of the wrong type is an error
that names the section and the key. Nothing in ``lab`` keeps a default of its own.

A notebook's ``parameters`` cell holds one variable, ``params``: papermill injects the
stage's section there (``lab.pipeline``); run by hand in JupyterLab it stays ``None`` and
:func:`load_config` reads the section from ``params.yaml``.

>>> from dataclasses import dataclass
>>> @dataclass
... class Demo:
...     seed: int = MISSING
...     sizes: list[int] = MISSING
>>> load_config(Demo, {"seed": 1, "sizes": [2, 3]}, section="demo").sizes
[2, 3]
>>> load_config(Demo, {"seed": 1, "sizes": [2], "typo": 0}, section="demo")
Traceback (most recent call last):
...
lab.params.ConfigError: params.yaml section 'demo': unknown key 'typo'
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

from omegaconf import MISSING, OmegaConf
from omegaconf.errors import ConfigKeyError, MissingMandatoryValue, OmegaConfBaseException

__all__ = ["MISSING", "ConfigError", "load_config", "to_dict"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A params section that does not match its schema (missing, unknown or mistyped key)."""


def _key_of(exc: OmegaConfBaseException) -> str:
    key = getattr(exc, "full_key", None) or getattr(exc, "key", None)
    return str(key) if key else "?"


def load_config(schema: type[T], params: Mapping[str, Any] | None, *, section: str, path: str | None = None) -> T:
    """Validate ``params`` (a ``params.yaml`` section) against ``schema``; return the dataclass.

    schema : a dataclass with ``MISSING`` fields (its ``__post_init__`` may check values and
    raise ValueError naming the key); params : the section as injected by
    papermill, or None to read ``section`` from ``params.yaml`` (``path`` overrides the file).
    Raises :class:`ConfigError` naming the section and the key at fault.
    """
    if params is None:
        from .config import load_params

        params = load_params(section, path=path)
    where = f"{path or 'params.yaml'} section '{section}'"
    if not isinstance(params, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(params).__name__}")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), dict(params))
        return OmegaConf.to_object(merged)
    except ConfigKeyError as exc:
        raise ConfigError(f"{where}: unknown key '{_key_of(exc)}'") from None
    except MissingMandatoryValue as exc:
        raise ConfigError(f"{where}: missing key '{_key_of(exc)}'") from None
    except OmegaConfBaseException as exc:
        msg = str(exc).splitlines()[0]
        raise ConfigError(f"{where}: key '{_key_of(exc)}': {msg}") from None
    except ValueError as exc:  # a schema's own check (its __post_init__), e.g. a value outside a set
        raise ConfigError(f"{where}: {exc}") from None


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass (nested) -> plain dict, e.g. to record it in a metrics file."""
    return OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)
