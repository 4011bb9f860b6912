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
  - Command line: cli.md
  - Calibration and its checks: calibration.md
  - Choosing the model; compaction in time: models.md
  - Performance and tests: performance.md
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
  # the data format page includes data/README.md (one source of text): --8<-- "data/README.md"
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
hooks:
  - docs/hooks.py
# the hook is code, not a page or an asset of the site
exclude_docs: |
  hooks.py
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
  # the pages link to files of the repository outside docs/ (../benchmarks/README.md, ../data/README.md): those
  # links are for readers of the pages on the forge; the site's own pages link within docs/
  links:
    not_found: info
    unrecognized_links: info
    anchors: info
