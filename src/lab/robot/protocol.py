"""XML-RPC on the wire, made strict: fault codes, a request parser that refuses DOCTYPE and
entity declarations (no entity expansion, so no "billion laughs"), bounded echoes, and a
response writer whose doubles are plain decimals (the XML-RPC spec has no exponent form).

>>> parse_request(b"<?xml version='1.0'?><methodCall><methodName>targets_pending</methodName>"
...               b"<params></params></methodCall>")
((), 'targets_pending')
>>> b"<double>0.00000000000000000001</double>" in dump_response(1e-20)
True
"""

from __future__ import annotations

import math
import xmlrpc.client
from decimal import Decimal
from typing import Any
from xml.parsers import expat

__all__ = [
    "FAULT_UNKNOWN_METHOD",
    "FAULT_BAD_ARGUMENTS",
    "FAULT_UNKNOWN_TARGET",
    "FAULT_STALE_TARGET",
    "FAULT_BAD_REQUEST",
    "FAULT_INTERNAL",
    "BadRequest",
    "short",
    "parse_request",
    "dump_response",
]

FAULT_UNKNOWN_METHOD = 1   # no such method
FAULT_BAD_ARGUMENTS = 2    # wrong argument count, type or value
FAULT_UNKNOWN_TARGET = 3   # an id that is not claimed: unknown, queued, or already reported
FAULT_STALE_TARGET = 4     # an id valid once: an earlier run, an expired lease, a released target
FAULT_BAD_REQUEST = 5      # not an XML-RPC call (malformed XML, DOCTYPE / entity declarations)
FAULT_INTERNAL = 6         # a server error (logged on the server; the message names nothing inside)

#: longest piece of a client's input echoed back in a fault message
ECHO_CHARS = 64


class BadRequest(ValueError):
    """The body is not an acceptable XML-RPC call."""


def short(value: Any, limit: int = ECHO_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters: what a fault may echo of the input.

    >>> short("x" * 100, 10), len(short("x" * 100, 10))
    ("'xxxxxx...", 10)
    """
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _no_doctype(*_args) -> None:
    raise BadRequest("DOCTYPE declarations are not accepted")


def _no_entity(*_args) -> None:
    raise BadRequest("entity declarations are not accepted")


def parse_request(data: bytes) -> tuple[tuple, str]:
    """``(params, method_name)`` of an XML-RPC call; :class:`BadRequest` for anything else."""
    u = xmlrpc.client.Unmarshaller(use_datetime=False, use_builtin_types=False)
    p = expat.ParserCreate(None, None)
    p.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    p.StartDoctypeDeclHandler = _no_doctype
    p.EntityDeclHandler = _no_entity
    p.buffer_text = True
    p.StartElementHandler = u.start
    p.EndElementHandler = u.end
    p.CharacterDataHandler = u.data
    u.xml(None, None)
    try:
        p.Parse(data, True)
        params, method = u.close(), u.getmethodname()
    except BadRequest:
        raise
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


class _Marshaller(xmlrpc.client.Marshaller):
    dispatch = dict(xmlrpc.client.Marshaller.dispatch)

    def dump_double(self, value, write):
        write("<value><double>")
        write(_plain_decimal(value))
        write("</double></value>\n")

    dispatch[float] = dump_double


def dump_response(result: Any) -> bytes:
    """A methodResponse holding ``result``, or a fault for an ``xmlrpc.client.Fault``."""
    m = _Marshaller("utf-8", allow_none=False)
    body = m.dumps(result if isinstance(result, xmlrpc.client.Fault) else (result,))
    return ("<?xml version='1.0'?>\n<methodResponse>\n" + body + "</methodResponse>\n").encode(
        "utf-8", "xmlcharrefreplace")
