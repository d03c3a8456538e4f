"""Count the printed equation numbers of a LaTeX paper from its source (docs/paper-map.md).

    python docs/count_equations.py PAPER.tex

prints, for every row of every ``align`` environment, the number LaTeX gives it ("-" for a
row with ``\\notag``/``\\nonumber``), its labels and the start of its text.  The rules are
amsmath's: each row (split at ``\\\\`` outside nested ``cases``/``bmatrix``/... environments)
takes the next number unless it carries ``\\notag`` or ``\\nonumber``; comments are dropped.
The script refuses a source that uses anything it does not model (``equation``,
``eqnarray``, ``gather``, ``multline``, ``subequations``, ``\\tag``, ``\\appendix``,
``\\setcounter``, ``\\numberwithin``), so a count it prints follows these rules exactly.
"""
from __future__ import annotations

import re
import sys

UNMODELLED = (r"\\begin\{(equation|eqnarray|gather|multline|flalign|alignat|subequations)\*?\}",
              r"\\tag\b", r"\\appendix\b", r"\\setcounter\b", r"\\numberwithin\b",
              r"\\begin\{align\*\}")
NESTED = r"cases|bmatrix|pmatrix|matrix|array|aligned|split"


def uncomment(src: str) -> str:
    """The source without its comments (an unescaped % to the end of its line)."""
    return "\n".join(re.split(r"(?<!\\)%", line, maxsplit=1)[0] for line in src.split("\n"))


def rows(src: str):
    """(number or None, labels, text, source line) of every align row, in order."""
    s = uncomment(src)
    for pattern in UNMODELLED:
        m = re.search(pattern, s)
        if m:
            raise SystemExit(f"count_equations: the source uses {m.group(0)!r}, which this "
                             "script does not model; count by hand")
    n = 0
    for env in re.finditer(r"\\begin\{align\}(.*?)\\end\{align\}", s, re.S):
        body = env.group(1)
        while True:  # hide the row breaks of nested environments, innermost first
            masked = re.sub(rf"\\begin\{{({NESTED})\}}((?:(?!\\begin\{{).)*?)\\end\{{\1\}}",
                            lambda m: m.group(0).replace("\\\\", " "), body, flags=re.S)
            if masked == body:
                break
            body = masked
        parts = re.split(r"\\\\", body)
        if len(parts) > 1 and not parts[-1].strip():
            parts = parts[:-1]
        line = s.count("\n", 0, env.start()) + 1
        for part in parts:
            numbered = not re.search(r"\\(notag|nonumber)\b", part)
            n += numbered
            yield (n if numbered else None, re.findall(r"\\label\{([^}]*)\}", part),
                   " ".join(part.split())[:80], line)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python docs/count_equations.py PAPER.tex", file=sys.stderr)
        return 2
    with open(argv[0], encoding="utf-8") as f:
        src = f.read()
    for number, labels, text, line in rows(src):
        print(f"{'-' if number is None else f'({number})':>6}  line {line:<5} "
              f"{','.join(labels):<34} {text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
