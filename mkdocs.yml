# The documentation site: `bash scripts/docs.sh` builds it (strict) into out/site;
# `.venv-docs/bin/mkdocs serve` serves it with live reload. Versions: docs/requirements.txt.
site_name: osteodrill
site_description: Bone-drilling reinforcement-learning environments over gRPC, with a haptic drill model fitted to published measurements.
docs_dir: docs
site_dir: out/site
exclude_docs: |
  /_ext/
  /requirements.txt
watch:
  - python-client/osteodrill
  - CHANGELOG.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.suggest
    - search.highlight
    - content.code.copy
  palette:
    - media: "(prefers-color-scheme: light)"
      scheme: default
      primary: blue grey
      accent: deep orange
      toggle:
        icon: material/weather-night
        name: Dark mode
    - media: "(prefers-color-scheme: dark)"
      scheme: slate
      primary: blue grey
      accent: deep orange
      toggle:
        icon: material/weather-sunny
        name: Light mode

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - attr_list
  - md_in_html
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [python-client]
          options:
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
              # the docstrings document some parameters together ("config, tables") and
              # leave the types to the signatures
              warn_unknown_params: false
              warn_missing_types: false
            merge_init_into_class: true
            members_order: source
            show_source: false
            show_if_no_docstring: true
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            line_length: 80
            signature_crossrefs: true
            heading_level: 2
            filters: ["!^_"]

nav:
  - Home: index.md
  - Install: install.md
  - Quick start: quickstart.md
  - Use from your library: library.md
  - Detectors: detectors.md
  - Training: training.md
  - Cluster (Ray): cluster.md
  - Snapshots, resilience, replay: snapshots.md
  - The server:
      - Running it: server/index.md
      - Latency and transports: server/latency.md
      - Running it for others: server/others.md
  - The model:
      - In one screen: model-overview.md
      - The full model: model.md
  - Calibration and validation:
      - Overview: calibration-validation.md
      - Calibration report: validation/calibration.md
      - Validation report: validation/report.md
  - Benchmarks: benchmarks.md
  - Determinism: determinism.md
  - Tasks: tasks.md
  - Scenarios: scenarios.md
  - Changelog: changelog.md
  - API reference:
      - Overview and facade: api/index.md
      - core: api/core.md
      - envs: api/envs.md
      - eval: api/eval.md
      - cluster: api/cluster.md
      - train: api/train.md
      - cli: api/cli.md
      - v1 (gRPC stubs): api/v1.md
