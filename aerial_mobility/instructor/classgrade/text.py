"""Runs in the grader (root or the instructor): student text as data in every output.

Names, emails, sids and ids come from the export, reasons and messages from the student's
code and folders: any of them may hold what a spreadsheet, a Markdown viewer or a terminal
would run. Each output has its one rule here:

- :func:`csv_cell`: OWASP's rule against CSV injection (a field that starts with ``=``,
  ``+``, ``-``, ``@``, TAB, CR or LF gets a leading ``'``), control characters other than
  TAB, CR and LF escaped (``\\x1b``, lone surrogates too; the csv module cannot even write
  a NUL); the writer quotes every field holding a line ending, so a row stays one row.
- :func:`markdown`: control and format characters (ESC, BEL, CR, LF, bidi overrides, ...)
  stripped or made spaces, HTML's ``& < > " '`` as entities, every other Markdown
  punctuation backslash-escaped: no tag, link, heading, table cell or emphasis can start.
- :func:`terminal`: control and format characters escaped (``\\x1b``, ``\\u202e``): the
  progress lines and error lines reach the instructor's terminal as plain text.
"""
import html
import unicodedata

#: Unicode categories that are not text to show: controls, format characters (bidi
#: overrides, zero-width), line and paragraph separators, lone surrogates.
_HIDDEN = ("Cc", "Cf", "Zl", "Zp", "Cs")
#: What a spreadsheet reads as the start of a formula (OWASP, CSV injection).
FORMULA_START = ("=", "+", "-", "@", "\t", "\r", "\n")
#: ASCII punctuation with a meaning in Markdown (CommonMark: any of it may be escaped),
#: less the five that become HTML entities.
_MARKDOWN = set("\\`*_{}[]()#+-.!|~:")


def _escape(char):
    code = ord(char)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 \
        else f"\\U{code:08x}"


def _hidden(char):
    return unicodedata.category(char) in _HIDDEN


def terminal(text):
    """``text`` for a terminal: every control or format character as an escape."""
    return "".join(_escape(c) if _hidden(c) else c for c in str(text))


def csv_cell(value):
    """One field of ``grades.csv``: neutralised, no character the csv module cannot write."""
    text = "".join(c if c in "\t\r\n" or not _hidden(c) else _escape(c) for c in str(value))
    return "'" + text if text.startswith(FORMULA_START) else text


def markdown(text):
    """``text`` as literal text in Markdown (and the HTML it may hold): one line."""
    out = []
    for c in str(text):
        if _hidden(c):
            if c.isspace() or c in "\x1c\x1d\x1e\x1f":
                out.append(" ")                      # TAB, CR, LF, separators: a space
            continue                                 # ESC, BEL, NUL, bidi: gone
        if c in "&<>\"'":
            out.append(html.escape(c, quote=True))
        elif c in _MARKDOWN:
            out.append("\\" + c)
        else:
            out.append(c)
    return "".join(out)
