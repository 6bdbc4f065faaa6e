"""The model-string parser: ``"WN + 2*AR1"`` or ``"WN(sigma2=1e-6) + AR1(phi=0.99, sigma2=1e-9)"``."""
from __future__ import annotations

__all__ = ["parse_model"]

import re

from ..errors import bad_input
from .base import PROCESS_TYPES, Process
from .sum import Sum


def parse_model(text: str) -> Sum:
    """Parse `"WN + 2*AR1"` or `"WN(sigma2=1e-6) + AR1(phi=0.99, sigma2=1e-9)"` into a `Sum`."""
    if not isinstance(text, str) or not text.strip():
        raise bad_input("model string", "text", text, "e.g. 'WN + 2*AR1' or 'WN(sigma2=1e-6) + RW(gamma2=1e-12)'")
    terms: list[Process] = []
    # split on '+' that is not inside parentheses or an exponent like 1e+5
    parts, depth, cur = [], 0, ""
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        if ch == "+" and depth == 0 and not (cur.rstrip()[-1:].lower() == "e" and cur.rstrip()[-2:-1].isdigit()):
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    pat = re.compile(r"^\s*(?:(\d+)\s*\*\s*)?([A-Za-z0-9]+)\s*(?:\((.*)\))?\s*$")
    for part in parts:
        m = pat.match(part)
        if not m:
            raise bad_input(f"model string {text!r}", "term", part.strip(), "[k*]NAME[(param=value, ...)]")
        count, name, args = int(m.group(1) or 1), m.group(2).upper(), m.group(3)
        if name == "GM":  # the usual name of a first-order Gauss-Markov process
            name = "AR1"
        if name not in PROCESS_TYPES:
            raise bad_input(f"model string {text!r}", "process", m.group(2), f"one of {', '.join(PROCESS_TYPES)}")
        cls = PROCESS_TYPES[name]
        pos, kw = [], {}
        if args and args.strip():
            for a in args.split(","):
                if "=" in a:
                    k, v = a.split("=", 1)
                    kw[k.strip()] = _num(v, text)
                else:
                    pos.append(_num(a, text))
        terms.extend([cls(*pos, **kw)] * count)
    return Sum(terms)


def _num(s: str, text: str) -> float:
    try:
        return float(s)
    except ValueError:
        raise bad_input(f"model string {text!r}", "parameter", s.strip(), "a number") from None

