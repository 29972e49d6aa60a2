"""Strings from a results folder (configuration and task names, parameters, error messages,
paths) are data: escaped for the format they are written into, so that a name can never become
Markdown, a spreadsheet formula or matplotlib mathtext. Pure functions of one string."""

from __future__ import annotations

import re
import unicodedata

# An underscore inside a word (`pi_D`) never opens emphasis in CommonMark: it stays as it is.
_MARKDOWN_SPECIAL = re.compile(r"([\\`*\[\]<>#|]|(?<![^\W_])_|_(?![^\W_]))")
# A spreadsheet runs a cell that starts with one of these as a formula (OWASP, CSV injection).
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def line(text: object) -> str:
    """`text` on one line: control characters (newline, CR, terminal escapes) and line or
    paragraph separators become spaces; invisible format characters (bidi overrides) go."""
    out = []
    for char in str(text):
        category = unicodedata.category(char)
        if category in ("Cc", "Zl", "Zp"):
            out.append(" ")
        elif category != "Cf":
            out.append(char)
    return "".join(out)


def markdown(text: object) -> str:
    """Literal text in a Markdown table cell, heading or list item: on one line, with
    backslash, `|`, backticks and the emphasis, link, HTML and heading marks escaped (`_`
    where it could open or close emphasis, i.e. not between two letters or digits)."""
    return _MARKDOWN_SPECIAL.sub(r"\\\1", line(text))


def csv_cell(value: object) -> object:
    """A CSV cell that a spreadsheet shows as text: a string starting like a formula gets a
    leading `'`; anything else (numbers included) is returned unchanged."""
    if isinstance(value, str) and value.startswith(_FORMULA_START):
        return "'" + value
    return value


def mpl(text: object) -> str:
    """Literal text in a matplotlib label or title: on one line, every `$` escaped (an even
    number of them would start mathtext)."""
    return line(text).replace("$", r"\$")


# LaTeX's special characters in text mode, each as a command that prints it.
_LATEX = {
    "\\": r"\textbackslash{}",
    "{": r"\{",
    "}": r"\}",
    "$": r"\$",
    "&": r"\&",
    "#": r"\#",
    "^": r"\textasciicircum{}",
    "_": r"\_",
    "~": r"\textasciitilde{}",
    "%": r"\%",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
}


# Symbols our own texts and numbers use, as the commands pdflatex prints them with.
_LATEX_SYMBOLS = {
    "±": r"$\pm$",
    "×": r"$\times$",
    "−": r"$-$",
    "→": r"$\rightarrow$",
    "≤": r"$\leq$",
    "≥": r"$\geq$",
    "–": "--",
    "—": "---",
    "’": "'",
    "µ": r"$\mu$",
}


def latex(text: object) -> str:
    """Literal text in LaTeX (text mode): on one line, every special character printed as
    itself (`pi_A & 50%` becomes `pi\\_A \\& 50\\%`), so a name can never become markup. Accented
    Latin letters stay (pdflatex's UTF-8 input prints them), a few symbols become their
    commands, and any other non-ASCII character is written as its code point (U+XXXX), which
    pdflatex cannot fail on."""
    out = []
    for char in line(text):
        if char in _LATEX:
            out.append(_LATEX[char])
        elif char in _LATEX_SYMBOLS:
            out.append(_LATEX_SYMBOLS[char])
        elif char.isascii() or ("\u00c0" <= char <= "\u017f" and char not in "×÷"):
            out.append(char)
        else:
            out.append(f"U+{ord(char):04X}")
    return "".join(out)
