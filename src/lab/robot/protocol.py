"""XML-RPC on the wire, made strict: fault codes, a request parser that refuses DOCTYPE and
entity declarations (:mod:`defusedxml`'s expat parser: no entity expansion, so no "billion
laughs", no external entities), bounded echoes without memory addresses, and responses from
:func:`xmlrpc.client.dumps` whose doubles are plain decimals (the XML-RPC spec has no
exponent form).

>>> parse_request(b"<?xml version='1.0'?><methodCall><methodName>targets_pending</methodName>"
...               b"<params></params></methodCall>")
((), 'targets_pending')
>>> b"<double>0.00000000000000000001</double>" in dump_response(1e-20)
True
"""

from __future__ import annotations

import math
import re
import xmlrpc.client
from decimal import Decimal
from typing import Any
from xml.parsers import expat

from defusedxml import DTDForbidden, EntitiesForbidden, ExternalReferenceForbidden
from defusedxml.xmlrpc import DefusedExpatParser

__all__ = [
    "FAULT_UNKNOWN_METHOD",
    "FAULT_BAD_ARGUMENTS",
    "FAULT_UNKNOWN_TARGET",
    "FAULT_STALE_TARGET",
    "FAULT_BAD_REQUEST",
    "FAULT_INTERNAL",
    "FAULT_NOT_OWNER",
    "FAULT_BUSY",
    "BadRequest",
    "short",
    "clip",
    "parse_request",
    "dump_response",
]

FAULT_UNKNOWN_METHOD = 1   # no such method
FAULT_BAD_ARGUMENTS = 2    # wrong argument count, type or value
FAULT_UNKNOWN_TARGET = 3   # an id that is not claimed: unknown, queued, or already reported
FAULT_STALE_TARGET = 4     # an id valid once: an earlier run, an expired lease, a released target
FAULT_BAD_REQUEST = 5      # not an XML-RPC call (malformed XML, DOCTYPE / entity declarations)
FAULT_INTERNAL = 6         # a server error (logged on the server; the message names nothing inside)
FAULT_NOT_OWNER = 7        # a target claimed by another client (session / connection), or a session hello() never issued
FAULT_BUSY = 8             # a retried call whose first run is still running: retry later (it is never run twice)

#: longest piece of a client's input echoed back in a fault message
ECHO_CHARS = 64


class BadRequest(ValueError):
    """The body is not an acceptable XML-RPC call."""


_ADDRESS = re.compile(r"\s+at 0x[0-9a-fA-F]+")
_OBJECT = re.compile(r"<(?:[\w]+\.)*(\w+) object>")


def clip(text: str, limit: int = ECHO_CHARS) -> str:
    """``text`` cut to ``limit`` characters (the last three ``...``): every echo of a client's
    input (faults, the pick log, the server log) goes through here.

    >>> clip("abcdefghij", 8)
    'abcde...'
    """
    text = str(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def short(value: Any, limit: int = ECHO_CHARS) -> str:
    """``repr(value)`` without memory addresses (`` at 0x...``), cut to ``limit``
    characters: what a fault may echo of the input.

    >>> short("x" * 100, 10), len(short("x" * 100, 10))
    ("'xxxxxx...", 10)
    >>> short(xmlrpc.client.DateTime("20240102T03:04:05"))
    "<DateTime '20240102T03:04:05'>"
    """
    try:
        text = _OBJECT.sub(r"<\1>", _ADDRESS.sub("", repr(value)))
    except RecursionError:
        text = f"<{type(value).__name__} nested too deeply>"
    return clip(text, limit)


def parse_request(data: bytes) -> tuple[tuple, str]:
    """``(params, method_name)`` of an XML-RPC call; :class:`BadRequest` for anything else.

    :func:`xmlrpc.client.loads` with :mod:`defusedxml`'s parser in place of the stdlib's:
    a DOCTYPE, an entity declaration or an external entity reference is refused.
    """
    u = xmlrpc.client.Unmarshaller(use_datetime=False, use_builtin_types=False)
    p = DefusedExpatParser(u, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    try:
        p.feed(data)
        p.close()
        params, method = u.close(), u.getmethodname()
    except DTDForbidden:
        raise BadRequest("DOCTYPE declarations are not accepted") from None
    except EntitiesForbidden:
        raise BadRequest("entity declarations are not accepted") from None
    except ExternalReferenceForbidden:
        raise BadRequest("external entity references are not accepted") from None
    except expat.ExpatError as exc:
        raise BadRequest(f"malformed XML: {expat.ErrorString(exc.code)} at line {exc.lineno}, "
                         f"column {exc.offset}") from None
    except (xmlrpc.client.ResponseError, ValueError, TypeError, KeyError, IndexError,
            OverflowError, AttributeError):
        raise BadRequest("not an XML-RPC methodCall (bad element or value)") from None
    if not isinstance(method, str):
        raise BadRequest("no methodName: not an XML-RPC methodCall")
    return params, method


def _plain_decimal(value: float) -> str:
    """Shortest round-trip decimal of ``value`` without an exponent."""
    if not math.isfinite(value):
        raise ValueError(f"XML-RPC has no double for {value}")
    text = format(Decimal(repr(value)), "f")
    return text if "." in text else text + ".0"


_DOUBLE = re.compile(r"<double>([^<]*)</double>")


def _plain_double(match: "re.Match[str]") -> str:
    return f"<double>{_plain_decimal(float(match.group(1)))}</double>"


def dump_response(result: Any) -> bytes:
    """A methodResponse holding ``result``, or a fault for an ``xmlrpc.client.Fault``:
    :func:`xmlrpc.client.dumps`, its doubles rewritten as plain decimals (a ``<double>`` tag
    cannot occur in its text otherwise: ``<`` in strings is escaped)."""
    if isinstance(result, xmlrpc.client.Fault):
        body = xmlrpc.client.dumps(result, methodresponse=True)
    else:
        body = xmlrpc.client.dumps((result,), methodresponse=True, allow_none=False)
    return _DOUBLE.sub(_plain_double, body).encode("utf-8", "xmlcharrefreplace")
