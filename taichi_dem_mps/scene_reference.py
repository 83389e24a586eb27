"""The scene-file reference, docs/scenes.md, written from the schema in config.py: every table and
key the loader accepts, with its type, default, unit, allowed values and meaning, and the presets'
values. Generated, so it cannot drift from the loader; tests/test_scene_reference.py checks it.

    python -m taichi_dem_mps.scene_reference --write     (or: ... > docs/scenes.md)
"""

import argparse
import sys
from dataclasses import MISSING, dataclass, is_dataclass
from pathlib import Path

from . import config
from .tradeoff import markdown_row

DOC = Path(__file__).resolve().parent.parent / "docs" / "scenes.md"
COMMAND = "python -m taichi_dem_mps.scene_reference --write"
# The keys of a scene file's top level: the scene's, and base, which read_scene_data reads first.
TOP = config.table_keys(config.SceneConfig) + (config.BASE,)
ITEM = 0  # a step into each table of an array of tables
NAME = "NAME"  # a step into each table of a table of tables by name ([materials.NAME])
STEPS = {"table": (), "array of tables": (ITEM,), "tables by name": (NAME,)}


@dataclass(frozen=True)
class Table:
    """A table of the scene file: its path from the top (keys, ITEM and NAME steps), what it is
    for, and its keys."""
    path: tuple
    doc: str
    keys: tuple

    @property
    def header(self):
        if not self.path:
            return "Top level"
        dotted = ".".join(str(step) for step in self.path if step != ITEM)
        return f"[[{dotted}]]" if self.path[-1] == ITEM else f"[{dotted}]"


def tables(keys=TOP, path=(), doc="The scene itself."):
    """Every table of a scene file, depth first from the top."""
    yield Table(path, doc, keys)
    for key in keys:
        if key.check.keys:
            yield from tables(key.check.keys, path + (key.name,) + STEPS[key.check.kind], key.doc)


def toml(value):
    """A default as it would be written in the file."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(map(toml, value)) + "]"
    if is_dataclass(value):
        return "its defaults"
    return "none" if value is None else repr(value)


def default_cell(key):
    if key.absent:
        return key.absent
    return "required" if key.default is MISSING else toml(key.default)


def cell(text):
    return str(text).replace("|", "\\|")


def sentence(text):
    return text[0].upper() + text[1:] + ("" if text.endswith(".") else ".")


def key_row(key, path):
    kind = key.check.kind
    if key.check.keys:
        kind += f", see {Table(path + (key.name,) + STEPS[key.check.kind], '', ()).header}"
    return markdown_row(map(cell, (f"`{key.name}`", kind, default_cell(key), key.unit,
                                   key.check.rule, key.doc)))


def table_section(table):
    lines = [f"## {table.header}", "", sentence(table.doc), "",
             markdown_row(("key", "type", "default", "unit", "allowed", "meaning")),
             markdown_row(["---"] * 6)]
    return lines + [key_row(key, table.path) for key in table.keys] + [""]


def preset_knobs():
    """(table, key) of every knob some preset sets, in the order the presets name them."""
    return list(dict.fromkeys((table, name) for preset in config.PRESETS.values()
                              for table, knobs in preset.items() for name in knobs))


def knob_default(table, name):
    top = {key.name: key for key in TOP}
    return {key.name: key for key in top[table].check.keys}[name].default


def presets_section():
    names = list(config.PRESETS)
    lines = ["## Presets", "",
             "`preset = \"NAME\"` at the top level (or `--preset NAME`) sets these knobs; a knob the "
             "file sets beside it wins. The reasons for each value are in `config.PRESETS`.", "",
             markdown_row(["knob", "default", *names]), markdown_row(["---"] * (len(names) + 2))]
    for table, name in preset_knobs():
        values = [toml(config.PRESETS[p][table][name]) if name in config.PRESETS[p].get(table, {})
                  else "-" for p in names]
        lines.append(markdown_row(map(cell, (f"`{table}.{name}`", toml(knob_default(table, name)),
                                             *values))))
    return lines + [""]


def render():
    """docs/scenes.md as it should be."""
    lines = ["# Scene files", "",
             f"Generated from the schema in `taichi_dem_mps/config.py` by `{COMMAND}`; edit the "
             "schema, not this file.", "",
             "A scene is a TOML file (`scenes/*.toml`). Each section below is one of its tables: "
             "`[name]` a table, `[[name]]` an array of tables, `[materials.NAME]` one table per "
             "material. A key the loader does not know, a missing required key or a value out of "
             "its allowed range stops the run with one message naming the key. Units: `l0` is a "
             "multiple of `solver.l0`, `-` none.", ""]
    for table in tables():
        lines += table_section(table)
    lines += presets_section()
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m taichi_dem_mps.scene_reference", description=__doc__)
    ap.add_argument("--write", action="store_true", help=f"write {DOC.name} (else print it)")
    args = ap.parse_args(argv)
    if args.write:
        DOC.parent.mkdir(exist_ok=True)
        DOC.write_text(render())
    else:
        sys.stdout.write(render())


if __name__ == "__main__":
    main()
