# The documentation site: `make docs` builds it with --strict (CI), `make docs-serve` serves it locally.
site_name: stzjax
site_description: Differentiable STZ model of acoustic softening and compaction in granular packs, with calibration
repo_url: https://github.com/stzjax/stzjax
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - The model: MODEL.md
  - Data format: data.md
  - Calibration and its checks: calibration.md
  - Performance: performance.md
  - Architecture: ARCHITECTURE.md
  - API reference:
      - Parameters and forward model: api/forward.md
      - Element and solvers: api/element.md
      - Data: api/data.md
      - Calibration: api/calibration.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  # the pages on calibration, performance and the data format include the README's and data/README.md's
  # sections (one source of text): --8<-- "README.md:section" between <!-- --8<-- [start:section] --> markers
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
validation:
  # the included README sections link to files relative to the repository root (docs/MODEL.md, benchmarks/...):
  # those links are for readers of the README on the forge; the site's own pages link within docs/
  links:
    not_found: info
    unrecognized_links: info
    anchors: info
