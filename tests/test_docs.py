"""The documentation site builds with ``mkdocs build --strict``.

Strict mode turns every warning into a failure: a link in README.md or docs/*.md
to a page or anchor that does not exist, a cross-reference to an API object that
is gone (the API overview links every name of ``stlqp._PUBLIC``), a docstring that
griffe cannot parse. The site is built into a temporary directory; nothing is
fetched from the network.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def api_pages() -> dict[str, Path]:
    """Module name -> its page under reference/ (the package itself is the API overview).

    The same rules as docs/gen_ref_pages.py: no page for ``__main__`` or for a module
    in a folder without ``__init__.py``.
    """
    pages = {}
    for path in sorted((ROOT / "src" / "stlqp").rglob("*.py")):
        parts = path.relative_to(ROOT / "src").with_suffix("").parts
        if "__pycache__" in parts or parts[-1] == "__main__":
            continue
        if not all((ROOT / "src").joinpath(*parts[:d], "__init__.py").is_file() for d in range(1, len(parts))):
            continue  # not in a package: no page (docs/gen_ref_pages.py)
        if parts[-1] == "__init__":
            parts = parts[:-1]
            page = Path(*parts, "index.html") if len(parts) > 1 else Path("index.html")
        else:
            page = Path(*parts).with_suffix(".html")
        pages[".".join(parts)] = page
    return pages


def test_docs_build_strict(tmp_path: Path) -> None:
    assert importlib.util.find_spec("mkdocs") is not None, (
        "mkdocs is not installed: pip install -e '.[docs]' (the test extra includes it)"
    )
    before = api_pages()
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "DISABLE_MKDOCS_2_WARNING": "true"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mkdocs",
            "build",
            "--strict",
            "-f",
            str(ROOT / "mkdocs.yml"),
            "-d",
            str(site),
        ],
        check=False,
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, "mkdocs build --strict failed:\n" + proc.stdout + proc.stderr

    assert (site / "index.html").is_file()
    # One page per module (modules present both before and after the build).
    after = api_pages()
    missing = [name for name, page in before.items() if name in after and not (site / "reference" / page).is_file()]
    assert not missing, f"modules without an API page: {missing}"
