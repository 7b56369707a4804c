# The documentation site: `make docs` builds it into site/ (offline: nothing is
# fetched, no web fonts, no remote inventories); tests/test_docs.py builds it
# with --strict, so a dangling link or reference fails `make test`.
# The navigation, the home page (from README.md) and the API reference (one page
# per module of src/stlqp, and the names of `import stlqp`) are generated at
# build time by docs/gen_ref_pages.py.
site_name: stlqp
site_description: Controller synthesis from STL specifications with prescribed-time CLF and CBF quadratic programs
docs_dir: docs
# Pages as plain .html files, so that the site can be browsed from disk (file://);
# the search box needs it served (python -m http.server -d site). No `offline`
# plugin: it would add a script loaded from a CDN to every page.
use_directory_urls: false
exclude_docs: |
  gen_ref_pages.py

theme:
  name: material
  font: false          # no web fonts: the system's fonts, nothing loaded from outside
  features:
    - navigation.indexes
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - pymdownx.highlight
  - pymdownx.superfences

# Every link and reference is checked; --strict turns these warnings into a failure.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - gen-files:
      scripts:
        - docs/gen_ref_pages.py
  - literate-nav:
      nav_file: SUMMARY.md
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            docstring_options:
              # griffe gives a @dataclass(init=False) class a synthetic __init__(self)
              # instead of the inherited one, then reports the documented parameters
              # of the real __init__ (stlqp.logic.stl.And and Or: "*args") as unknown.
              # Only this check is off; every other docstring warning fails --strict.
              warn_unknown_params: false
            docstring_section_style: table
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            show_if_no_docstring: false
