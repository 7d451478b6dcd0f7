"""Write the generated parts of the docs: every command's options and every calculus's parameters.

    python docs/generate.py           # rewrite the generated sections in place
    python docs/generate.py --check   # exit 1 (listing them) if any generated section is stale

A generated section sits between two marker comments in a Markdown file,

    <!-- generated: options build -->
    ...
    <!-- end generated -->

and everything outside the markers is hand-written prose that this script leaves as it is. The
options come from the click commands themselves (``certgrid.cli.main.cli``: each command's
``params``, rendered as ``certgrid CMD --help`` renders them), the calculi from
``certgrid.fusion.METHODS`` (what ``certgrid methods --json`` prints). Citations of the papers
are written as the docs cite them, by key (``docs/references.md``).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path

import click

DOCS = Path(__file__).resolve().parent

BEGIN = re.compile(r"^<!-- generated: (?P<name>[^>]*?) -->\n", re.M)
END = "<!-- end generated -->\n"


def cell(text: str) -> str:
    """``text`` as one Markdown table cell."""
    return " ".join(text.split()).replace("|", "\\|")


# --- commands -------------------------------------------------------------------------------------


def commands() -> dict[str, click.Command]:
    """Every ``certgrid`` command by name, in the order ``certgrid --help`` lists them."""
    from certgrid.cli.main import cli

    ctx = click.Context(cli, info_name="certgrid")
    return {name: cli.get_command(ctx, name) for name in cli.list_commands(ctx)}


def options_table(name: str, command: click.Command) -> str:
    """The usage line and the table of one command's options, as ``certgrid NAME --help`` gives them."""
    from certgrid.cli.main import cli

    ctx = click.Context(command, info_name=name, parent=click.Context(cli, info_name="certgrid"))
    usage = " ".join(command.collect_usage_pieces(ctx))
    rows = []
    for param in command.params:  # options only: arguments are in the usage line (newer click gives them a record)
        record = param.get_help_record(ctx) if isinstance(param, click.Option) and not param.hidden else None
        if record is not None:
            opts, meaning = record
            rows.append(f"| `{cell(opts)}` | {cell(meaning) or '&nbsp;'} |")
    lines = [f"`certgrid {name} {usage}`", ""]
    if rows:
        opts, meaning = command.get_help_option(ctx).get_help_record(ctx)  # click's own line
        lines += ["| option | meaning |", "|---|---|", *rows, f"| `{cell(opts)}` | {cell(meaning)} |"]
    return "\n".join(lines) + "\n"


def commands_table(found: dict[str, click.Command]) -> str:
    """One row per command: its name (a link to its section) and the first line of its help."""
    rows = [
        f"| [`{name}`](#{name}) | {cell(command.get_short_help_str(limit=300))} |" for name, command in found.items()
    ]
    return "\n".join(["| command | what it does |", "|---|---|", *rows]) + "\n"


# --- calculi --------------------------------------------------------------------------------------


def literal(value) -> str:
    """A parameter value as it is written in the TOML config."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def default_text(default) -> str:
    """A default, or the defaults per sensor model (``None``: every other model)."""
    if not isinstance(default, dict):
        return f"`{literal(default)}`"
    other = default.get(None)
    shown = [f"`{literal(other)}`"] if None in default else []
    shown += [f"{model}: `{literal(v)}`" for model, v in default.items() if model is not None and v != other]
    return "; ".join(shown)


def allowed_text(param) -> str:
    """What values the config accepts for ``param``."""
    if param.choices:
        return ", ".join(f"`{literal(c)}`" for c in param.choices)
    if param.kind is bool:
        return "`true`, `false`"
    if param.kind is str:
        return "text"
    low, high = param.low, param.high
    number = "whole number" if param.whole else "number"
    if low is not None and high is not None:
        return f"{number} in [{low:g}, {high:g}]"
    if low is not None:
        return f"{number} >= {low:g}"
    if high is not None:
        return f"{number} <= {high:g}"
    return number


def parameters_table(name: str, calculus) -> str:
    """The ``[method.NAME]`` parameters of one calculus, with defaults, allowed values and sources."""
    lines = [
        f"*{cell(calculus.summary)}.* References: {cell(calculus.references)}.",
        "",
        f"Order-dependent: {'yes' if calculus.order_dependent else 'no'}"
        + "".join(f" (yes with `{m}`)" for m in getattr(calculus, "order_dependent_models", ()))
        + ". "
        f"Sensor models (`model`): {', '.join(f'`{m}`' for m in calculus.models) or 'its paper’s own only'}. "
        "Presets: "
        + (
            "; ".join(
                f"`{p}` ({', '.join(f'{k} = {literal(v)}' for k, v in values.items())})"
                for p, values in calculus.presets.items()
            )
            or "none (`--preset` changes nothing)"
        )
        + ".",
        "",
        f"Map combining: {cell(calculus.combining or 'none: ' + calculus.no_combining)}.",
        "",
        "| layer (NPZ) | what it holds |",
        "|---|---|",
        *(f"| `{layer}` | {cell(doc)} |" for layer, doc in calculus.layers_doc.items()),
        "",
    ]
    if not calculus.params:
        return "\n".join([*lines, f"`[method.{name}]` takes no parameters: the paper's constants are used."]) + "\n"
    lines += [
        f"| `[method.{name}]` key | default | allowed | meaning | source |",
        "|---|---|---|---|---|",
        *(
            f"| `{p.name}` | {default_text(p.default)} | {allowed_text(p)} | {cell(p.doc)} | {cell(p.reference)} |"
            for p in calculus.params
        ),
    ]
    return "\n".join(lines) + "\n"


def calculi_table(methods: dict) -> str:
    """One row per calculus: name (a link to its section), summary, order, models."""
    rows = [
        f"| [`{name}`](#{name}) | {cell(calc.summary)} | {'time order' if calc.order_dependent else 'free'}"
        + "".join(f" (time order with `{m}`)" for m in getattr(calc, "order_dependent_models", ()))
        + " "
        f"| {', '.join(f'`{m}`' for m in calc.models) or '—'} |"
        for name, calc in methods.items()
    ]
    return "\n".join(["| method | what it keeps and does | order | sensor models |", "|---|---|---|---|", *rows]) + "\n"


# --- the sections ---------------------------------------------------------------------------------


def sections() -> dict[str, dict[str, Callable[[], str]]]:
    """File name -> section name -> the function that writes it."""
    from certgrid.fusion import METHODS

    found = commands()
    command_sections = {"commands": lambda: commands_table(found)}
    for name, command in found.items():
        command_sections[f"options {name}"] = lambda name=name, command=command: options_table(name, command)
    calculus_sections = {"calculi": lambda: calculi_table(METHODS)}
    for name, calculus in METHODS.items():
        calculus_sections[f"parameters {name}"] = lambda name=name, c=calculus: parameters_table(name, c)
    return {"commands.md": command_sections, "calculi.md": calculus_sections}


def regenerate(text: str, writers: dict[str, Callable[[], str]], path: str) -> tuple[str, list[str]]:
    """``text`` with each generated section rewritten, and the problems found (unknown or missing sections)."""
    out, problems, seen, pos = [], [], set(), 0
    for begin in BEGIN.finditer(text):
        if begin.start() < pos:
            continue
        name = begin["name"].strip()
        end = text.find(END, begin.end())
        if end < 0:
            problems.append(f"{path}: section '{name}' has no '{END.strip()}'")
            break
        out.append(text[pos : begin.end()])
        if name in writers:
            out.append(writers[name]())
            seen.add(name)
        else:
            problems.append(f"{path}: section '{name}' is not one this script writes")
            out.append(text[begin.end() : end])
        out.append(END)
        pos = end + len(END)
    out.append(text[pos:])
    problems += [
        f"{path}: no section '{name}' (add '<!-- generated: {name} -->')" for name in writers if name not in seen
    ]
    return "".join(out), problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a generated section is stale; write nothing")
    args = parser.parse_args(argv)
    stale, problems = [], []
    for filename, writers in sections().items():
        path = DOCS / filename
        text = path.read_text(encoding="utf-8")
        new, found = regenerate(text, writers, f"docs/{filename}")
        problems += found
        if new != text:
            stale.append(f"docs/{filename}")
            if not args.check:
                path.write_text(new, encoding="utf-8")
    for problem in problems:
        print(problem, file=sys.stderr)
    if args.check and stale:
        print(f"stale: {', '.join(stale)} (run python docs/generate.py)", file=sys.stderr)
        return 1
    if not args.check:
        print(f"rewrote {', '.join(stale)}" if stale else "docs up to date")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
