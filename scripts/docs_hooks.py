"""MkDocs hooks (mkdocs.yml ``hooks:``): the reference pages made from the code at build time.

A page holds a marker where a generated part goes, so its prose stays in ``docs/``:

- ``<!-- generated: rest -->``: every operation of the service's OpenAPI schema (method,
  path, what it does, its parameters, body and answers), then every schema with its fields;
- ``<!-- generated: sensors -->``: the sensors file's keys, from ``sim_core.sensors``;
- ``<!-- generated: export-formats -->``: the export formats, from ``tuner.export``.

Made from the running code, they cannot drift from it.
"""

from __future__ import annotations

import dataclasses
import functools
import tempfile
from typing import Any

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import Files
from mkdocs.structure.pages import Page


def _cell(text: Any) -> str:
    """A Markdown table cell: one line, pipes escaped."""
    return " ".join(str(text if text is not None else "").split()).replace("|", "\\|")


def _type(schema: dict[str, Any]) -> str:
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#schema-{name.lower()})"
    if "anyOf" in schema:
        return " or ".join(_type(s) for s in schema["anyOf"])
    if "enum" in schema:
        return " \\| ".join(f"`{v}`" for v in schema["enum"])
    t = schema.get("type", "any")
    if t == "array":
        return f"array of {_type(schema.get('items', {}))}"
    if "const" in schema:
        return f"`{schema['const']}`"
    return str(t)


@functools.cache
def _openapi() -> dict[str, Any]:
    from api.app import create_app
    from api.settings import Settings

    with tempfile.TemporaryDirectory() as d:
        app = create_app(Settings.from_env({}, db_url=f"sqlite:///{d}/docs.db"), dashboard=False)
        return app.openapi()


def rest_markdown() -> str:
    """The REST reference: operations grouped by tag, then the schemas."""
    doc = _openapi()
    out: list[str] = []
    by_tag: dict[str, list[tuple[str, str, dict[str, Any]]]] = {}
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            tag = (op.get("tags") or ["service"])[0]
            by_tag.setdefault(tag, []).append((method.upper(), path, op))
    for tag, ops in by_tag.items():
        out += [f"## {tag.capitalize()}", ""]
        for method, path, op in ops:
            out += [f"### `{method} {path}`", ""]
            desc = op.get("description") or op.get("summary") or ""
            out += [desc.strip(), ""] if desc else []
            params = op.get("parameters") or []
            if params:
                out += [
                    "| parameter | in | type | required | description |",
                    "| --- | --- | --- | --- | --- |",
                ]
                for p in params:
                    out.append(
                        f"| `{p['name']}` | {p['in']} | {_cell(_type(p.get('schema', {})))} | "
                        f"{'yes' if p.get('required') else 'no'} | "
                        f"{_cell(p.get('description') or p.get('schema', {}).get('description'))} |"
                    )
                out.append("")
            body = op.get("requestBody", {}).get("content", {})
            for media, content in body.items():
                out += [f"Body ({media}): {_type(content.get('schema', {}))}.", ""]
            answers = [
                f"`{code}` {_cell(r.get('description'))}"
                for code, r in op.get("responses", {}).items()
            ]
            out += ["Answers: " + "; ".join(answers) + ".", ""]
    out += ["## Schemas", ""]
    for name, schema in doc.get("components", {}).get("schemas", {}).items():
        out += [f"### {name} {{: #schema-{name.lower()} }}", ""]
        if schema.get("description"):
            out += [schema["description"].strip(), ""]
        props = schema.get("properties") or {}
        if props:
            required = set(schema.get("required") or [])
            out += [
                "| field | type | required | default | description |",
                "| --- | --- | --- | --- | --- |",
            ]
            for field, s in props.items():
                default = f"`{s['default']!r}`" if "default" in s else ""
                out.append(
                    f"| `{field}` | {_cell(_type(s))} | {'yes' if field in required else 'no'} | "
                    f"{_cell(default)} | {_cell(s.get('description'))} |"
                )
            out.append("")
        elif "enum" in schema:
            out += ["One of " + ", ".join(f"`{v}`" for v in schema["enum"]) + ".", ""]
    return "\n".join(out)


def sensors_markdown() -> str:
    """The sensors file's sections and keys, with the ``typical`` suite's values."""
    from sim_core.sensors import TYPICAL, SensorSuite

    units = {"usbl": "m", "depth": "m", "dvl": "m/s"}
    meaning = {
        "rate": "samples per second, Hz",
        "latency": "age of a sample when it reaches the loop, s",
        "dropout": "probability that a sample is lost, 0 to 1",
        "sigma": "one-sigma noise of a sample, {unit}",
        "sigma_range": "one-sigma noise as a fraction of the slant range to the transceiver",
        "sigma_min": "the least one-sigma noise of a fix, m",
        "origin": "where the transceiver is, NED, m",
        "sigma_angle": "one-sigma noise of roll, pitch and yaw, rad",
        "sigma_rate": "one-sigma noise of the Euler-angle rates, rad/s",
    }
    rows = ["| section | key | typical | meaning |", "| --- | --- | --- | --- |"]
    for f in dataclasses.fields(SensorSuite):
        sensor, _, key = f.name.partition("_")
        text = meaning[key].format(unit=units.get(sensor, ""))
        rows.append(f"| `[{sensor}]` | `{key}` | `{getattr(TYPICAL, f.name)!r}` | {text} |")
    return "\n".join(rows)


def export_formats_markdown() -> str:
    """The export formats and their media types."""
    from tuner.export import DEFAULT_NODE, FORMATS

    rows = ["| `--format` | media type | file | ", "| --- | --- | --- |"]
    rows += [f"| `{k}` | `{m}` | `STUDY{s}` |" for k, (m, s) in FORMATS.items()]
    return "\n".join(rows) + f"\n\nThe ROS 2 node name defaults to `{DEFAULT_NODE}`."


GENERATED = {
    "rest": rest_markdown,
    "sensors": sensors_markdown,
    "export-formats": export_formats_markdown,
}


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, files: Files) -> str:
    """Replace each ``<!-- generated: NAME -->`` marker with its part."""
    for name, make in GENERATED.items():
        marker = f"<!-- generated: {name} -->"
        if marker in markdown:
            markdown = markdown.replace(marker, make())
    return markdown
