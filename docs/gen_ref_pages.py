"""Generate the site's moving parts at build time (run by the mkdocs-gen-files plugin).

Nothing here is written to disk: every page goes into mkdocs-gen-files' virtual
docs tree, so the site follows the package and docs/ as they are when it is
built.

* ``index.md`` (the home page) from README.md, unless docs/index.md exists;
  examples/README.md (with the spec files it links) and benchmarks/README.md
  as pages too, because README and docs/*.md link to them.
* Links that point from a page to a repository file the site publishes
  (``docs/method.md`` in README, ``../examples/README.md`` in docs/cli.md) are
  rewritten to the site page, so the Markdown files keep links that work in the
  repository. Any other link is left alone, and ``mkdocs build --strict``
  fails on it if it dangles.
* ``reference/``: one page per module under src/stlqp (``::: stlqp.x.y``), and
  ``reference/index.md``, the API overview: the names ``import stlqp`` exports
  (``stlqp._PUBLIC``), each linked to its definition (a name whose definition
  is gone is a dangling reference and fails the strict build).
* ``SUMMARY.md``, the navigation (mkdocs-literate-nav): the known pages in
  reading order when present, then any other page found in docs/, then the API
  reference.
"""

from __future__ import annotations

import ast
import logging
import posixpath
import re
from pathlib import Path

import griffe
import mkdocs_gen_files
from mkdocs.structure.files import InclusionLevel

log = logging.getLogger("mkdocs.plugins.gen_ref_pages")

EDITOR = mkdocs_gen_files.FilesEditor.current()
ROOT = Path(__file__).resolve().parents[1]  # this file is docs/gen_ref_pages.py
DOCS = Path(EDITOR.config.docs_dir).resolve()
SRC = ROOT / "src"
PACKAGE = "stlqp"
REF = "reference"

# docs/ pages in reading order, with their titles in the navigation. Pages that
# are missing are skipped; pages in docs/ that are not listed follow them.
KNOWN_PAGES = [
    ("tutorial.md", "Tutorial"),
    ("method.md", "The method"),
    ("spec-format.md", "Spec format"),
    ("cli.md", "Command line"),
    ("sweeps.md", "Sweeps"),
    ("mujoco.md", "MuJoCo plant"),
    ("robustness.md", "Robustness"),
    ("examples/README.md", "Examples"),
    ("performance.md", "Performance"),
    ("benchmarks/README.md", "Benchmarks"),
    ("architecture.md", "Architecture"),
    ("bridging.md", "Bridging"),
    ("batch-solver.md", "Batch solver"),
]


# --------------------------------------------------------------------------
# Repository files published as pages, and the link rewriting.


def published_files() -> dict[str, str]:
    """Repository path -> site path for the files outside docs/ that the site carries."""
    out: dict[str, str] = {}
    if not (DOCS / "index.md").exists():
        out["README.md"] = "index.md"
    for folder in ("examples", "benchmarks"):
        if (ROOT / folder / "README.md").is_file():
            out[f"{folder}/README.md"] = f"{folder}/README.md"
    for spec in sorted((ROOT / "examples").glob("*.toml")):
        out[f"examples/{spec.name}"] = f"examples/{spec.name}"
    return out


LINK = re.compile(r"(\]\()(<[^>]*>|[^)\s]+)")
SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
ROLE = re.compile(r":(?:[a-z]+:)?[a-z]+:(`[^`]+`)")
FENCE = re.compile(r"^\s*(```|~~~)")


def rewrite_links(
    text: str, repo_path: str, site_path: str, site_of: dict[str, str]
) -> str:
    """Point the links of a page (repo_path, shown at site_path) at site paths.

    Only links whose target is a repository file in site_of change; the others
    (URLs, anchors, links inside docs/, dangling links) are kept as written.
    """
    here_repo = posixpath.dirname(repo_path)
    here_site = posixpath.dirname(site_path)

    def fix(match: re.Match[str]) -> str:
        raw = match.group(2)
        target = raw[1:-1] if raw.startswith("<") else raw
        if not target or target.startswith(("#", "/")) or SCHEME.match(target):
            return match.group(0)
        path, sep, fragment = target.partition("#")
        repo_target = posixpath.normpath(posixpath.join(here_repo, path))
        site_target = site_of.get(repo_target)
        if site_target is None:
            return match.group(0)
        new = posixpath.relpath(site_target, here_site or ".") + sep + fragment
        return match.group(1) + new

    lines, fenced = [], False
    for line in text.splitlines(keepends=True):
        if FENCE.match(line):
            fenced = not fenced
        lines.append(line if fenced else LINK.sub(fix, line))
    return "".join(lines)


def docs_pages() -> list[str]:
    """The Markdown pages that are files in docs/, as paths relative to docs/."""
    return sorted(
        f.src_uri
        for f in EDITOR.files
        if f.is_documentation_page() and getattr(f, "generated_by", None) is None
    )


def publish_and_relink() -> list[str]:
    """Publish the repository files, rewrite links to them; return the site's pages."""
    published = published_files()
    pages = docs_pages()
    site_of = {f"docs/{page}": page for page in pages} | published

    for repo_path, site_path in published.items():
        source = ROOT / repo_path
        if repo_path.endswith(".md"):
            text = rewrite_links(
                source.read_text(encoding="utf-8"), repo_path, site_path, site_of
            )
            with mkdocs_gen_files.open(site_path, "w") as out:
                out.write(text)
            mkdocs_gen_files.set_edit_path(
                site_path, posixpath.relpath(repo_path, "docs")
            )
        else:
            with mkdocs_gen_files.open(site_path, "wb") as out:
                out.write(source.read_bytes())

    for page in pages:
        text = (DOCS / page).read_text(encoding="utf-8")
        new = rewrite_links(text, f"docs/{page}", page, site_of)
        if new != text:
            with mkdocs_gen_files.open(page, "w") as out:
                out.write(new)

    return sorted(set(pages) | {p for p in published.values() if p.endswith(".md")})


# --------------------------------------------------------------------------
# API reference.


def module_pages() -> list[tuple[tuple[str, ...], str]]:
    """One page per module under src/stlqp: (module path parts, page path under reference/).

    The package ``stlqp`` itself has no page of its own: its page is the API
    overview (reference/index.md). Modules in a folder without ``__init__.py``
    are not in a package (griffe does not find them) and get no page.
    """
    out = []
    for path in sorted((SRC / PACKAGE).rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        if (
            "__pycache__" in parts
            or not all(p.isidentifier() for p in parts)
            or parts[-1] == "__main__"
        ):
            continue
        if not all(
            (SRC.joinpath(*parts[:depth]) / "__init__.py").is_file()
            for depth in range(1, len(parts))
        ):
            log.info(
                "gen_ref_pages: %s is not in a package (no __init__.py); no page",
                path.relative_to(ROOT),
            )
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
            if len(parts) == 1:
                continue
            page = Path(*parts, "index.md")
        else:
            page = Path(*parts).with_suffix(".md")
        out.append((parts, page.as_posix()))
    return out


def write_module_pages(pages: list[tuple[tuple[str, ...], str]]) -> None:
    for parts, page in pages:
        with mkdocs_gen_files.open(f"{REF}/{page}", "w") as out:
            out.write(f"::: {'.'.join(parts)}\n    options:\n      heading_level: 1\n")
        base = Path("src", *parts)
        source = (
            base / "__init__.py"
            if page.endswith("/index.md")
            else base.with_suffix(".py")
        )
        mkdocs_gen_files.set_edit_path(
            f"{REF}/{page}", posixpath.relpath(source.as_posix(), "docs")
        )


def public_names() -> tuple[list[tuple[str, list[tuple[str, str]]]], set[str]]:
    """``stlqp._PUBLIC`` and ``stlqp._MODULES`` read from the source (nothing is imported).

    Returns ``[(group, [(name, module)])]``, the groups being the comment lines
    inside the dict literal, and the names that are modules themselves.
    """
    init = SRC / PACKAGE / "__init__.py"
    source = init.read_text(encoding="utf-8")
    table, modules = None, set()
    for node in ast.parse(source).body:
        if isinstance(node, ast.AnnAssign):
            target = node.target
        elif isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
        else:
            continue
        if not isinstance(target, ast.Name) or node.value is None:
            continue
        if target.id == "_PUBLIC" and isinstance(node.value, ast.Dict):
            table = node.value
        elif target.id == "_MODULES":
            for sub in ast.walk(node.value):
                if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
                    modules.add(sub.value)
    if table is None:
        log.warning(
            "%s: no dict literal _PUBLIC; the API overview lists no names", init
        )
        return [], modules
    lines = source.splitlines()
    groups: list[tuple[str, list[tuple[str, str]]]] = []
    previous = table.lineno
    for key, value in zip(table.keys, table.values):
        comments = [
            ln.strip()[1:].strip()
            for ln in lines[previous : key.lineno - 1]
            if ln.strip().startswith("#")
        ]
        if comments or not groups:
            groups.append((comments[-1] if comments else "", []))
        groups[-1][1].append((ast.literal_eval(key), ast.literal_eval(value)))
        previous = key.lineno
    return groups, modules


def module_exists(module: str) -> bool:
    base = SRC.joinpath(*module.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def summary_of(package, ident: str) -> str:
    """First paragraph of the docstring of ``ident`` (static analysis), or ''."""
    if package is None:
        return ""
    try:
        obj = package[ident[len(PACKAGE) + 1 :]]
        doc = obj.docstring
    except (
        KeyError,
        griffe.GriffeError,
    ):  # gone: the link to it dangles, the strict build says so
        return ""
    if doc is None:
        return ""
    first = doc.value.strip().split("\n\n")[0].replace("\n", " ")
    return ROLE.sub(r"\1", first)  # ":class:`Formula`" -> "`Formula`"


def write_overview() -> None:
    """The API overview: every name of ``import stlqp as sq``, linked to its definition."""
    try:
        package = griffe.load(PACKAGE, search_paths=[str(SRC)], resolve_aliases=False)
    except (
        ImportError,
        griffe.GriffeError,
    ) as exc:  # the page is still written, without summaries
        log.info(
            "gen_ref_pages: griffe could not load %s (%s); no summaries", PACKAGE, exc
        )
        package = None

    text = [
        "# API overview\n\n",
        "`import stlqp as sq` offers the names below, each loaded from its module on first use\n",
        "(`sq.Ball` is `stlqp.sets.smooth.Ball`). Each name links to its definition in the\n",
        "module pages that follow.\n\n",
        f"::: {PACKAGE}\n    options:\n      members: false\n      show_root_heading: false\n      show_root_toc_entry: false\n\n",
    ]
    groups, module_names = public_names()
    for group, names in groups:
        if group:
            text.append(f"## {group[:1].upper()}{group[1:]}\n\n")
        for name, module in names:
            if not module_exists(module):
                log.warning(
                    "stlqp._PUBLIC: %r -> %r: no such module under src/", name, module
                )
            if name in module_names:
                target, where = module, module.rpartition(".")[0] or module
            else:
                target, where = f"{module}.{name}", module
            summary = summary_of(package, target)
            text.append(
                f"- [`sq.{name}`][{target}] ([`{where}`][{where}]){': ' + summary if summary else ''}\n"
            )
        text.append("\n")
    with mkdocs_gen_files.open(f"{REF}/index.md", "w") as out:
        out.write("".join(text))
    mkdocs_gen_files.set_edit_path(f"{REF}/index.md", "../src/stlqp/__init__.py")


# --------------------------------------------------------------------------
# Navigation.


def title_of(page: str) -> str:
    stem = posixpath.splitext(posixpath.basename(page))[0]
    if stem.lower() in ("readme", "index"):
        stem = posixpath.basename(posixpath.dirname(page)) or "Home"
    words = stem.replace("-", " ").replace("_", " ")
    return words[:1].upper() + words[1:]


def write_nav(pages: list[str], modules: list[tuple[tuple[str, ...], str]]) -> None:
    known = dict(KNOWN_PAGES)
    ordered = [p for p, _ in KNOWN_PAGES if p in pages]
    rest = [p for p in pages if p not in known and p != "index.md"]
    lines = []
    if "index.md" in pages:
        lines.append("* [Home](index.md)\n")
    for page in ordered + rest:
        lines.append(f"* [{known.get(page) or title_of(page)}]({page})\n")
    lines.append("* API reference\n")
    lines.append(f"    * [API overview: stlqp]({REF}/index.md)\n")
    for parts, page in modules:
        lines.append(f"{'    ' * (len(parts) - 1)}* [{parts[-1]}]({REF}/{page})\n")
    with mkdocs_gen_files.open("SUMMARY.md", "w") as out:
        out.write("".join(lines))
    # Read by literate-nav, not a page of the site.
    EDITOR.files.get_file_from_path("SUMMARY.md").inclusion = InclusionLevel.EXCLUDED


site_pages = publish_and_relink()
modules = module_pages()
write_module_pages(modules)
write_overview()
write_nav(site_pages, modules)
