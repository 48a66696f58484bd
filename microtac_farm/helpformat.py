"""The ``farm`` commands' help layout: each option's default shown, prose wrapped to the terminal,
and example lines (indented by two spaces) kept as written."""

from __future__ import annotations

import argparse
import textwrap


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``(default: ...)`` after every option's help; descriptions and epilogs wrap paragraph by
    paragraph, except lines that start with two spaces (examples), which stay as they are."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out, prose = [], []

        def flush():
            if prose:
                out.append(textwrap.fill(" ".join(prose), width, initial_indent=indent,
                                         subsequent_indent=indent))
                prose.clear()

        for line in text.splitlines():
            if line.startswith("  ") or not line.strip():
                flush()
                out.append(indent + line)
            else:
                prose.append(line.strip())
        flush()
        return "\n".join(out)

    def _get_help_string(self, action) -> str:
        text = action.help or ""
        if "default" in text.lower() or action.default is argparse.SUPPRESS:
            return text  # says its default in its own words
        if action.option_strings and action.nargs != 0 or action.nargs in ("?", "*"):
            return text + " (default: %(default)s)"
        return text
