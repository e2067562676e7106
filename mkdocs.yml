# The documentation site: `bash scripts/docs.sh` builds it (strict) into out/site;
# `.venv-docs/bin/mkdocs serve` serves it with live reload. Versions: docs/requirements.txt.
site_name: osteodrill
site_description: Bone-drilling reinforcement-learning environments over gRPC, with a haptic drill model fitted to published measurements.
docs_dir: docs
site_dir: out/site
exclude_docs: |
  /_ext/
  /requirements.txt
validation:
  anchors: warn  # a link to a heading that is not there fails the strict build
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
  - Tutorials:
      - Your first hour: tutorials/first-hour.md
      - Quick start in Python: tutorials/quickstart.md
  - How-to guides:
      - Install the package: how-to/install.md
      - Use it from SB3, CleanRL, RLlib, TorchRL: how-to/library.md
      - Train a policy or a detector: training.md
      - Add your own detector: how-to/detectors.md
      - Recalibrate with your own measurements: how-to/calibrate.md
      - Run a shared server for a lab: how-to/shared-server.md
      - Snapshots, resilience, replay: how-to/snapshots.md
      - Run on a Ray cluster: how-to/cluster.md
      - Run the paper's scenarios: how-to/scenarios.md
      - Run the standard baselines: how-to/baselines.md
  - Reference:
      - Tasks:
          - Overview: reference/tasks/index.md
          - FeedControl-v3: reference/tasks/FeedControl-v3.md
          - FeedControl-v2: reference/tasks/FeedControl-v2.md
          - Breakthrough-v5: reference/tasks/Breakthrough-v5.md
          - Breakthrough-v4: reference/tasks/Breakthrough-v4.md
          - Breakthrough-v3: reference/tasks/Breakthrough-v3.md
      - Configuration: reference/configuration.md
      - Versions: reference/versions.md
      - Command line: reference/cli.md
      - Errors: reference/errors.md
      - The server: reference/server.md
      - Wire protocol: api/v1.md
      - Python API:
          - Overview and facade: api/index.md
          - core: api/core.md
          - envs: api/envs.md
          - eval: api/eval.md
          - cluster: api/cluster.md
          - train: api/train.md
          - cli: api/cli.md
  - Explanation:
      - The two tasks: explanation/tasks.md
      - The model in one screen: explanation/model-overview.md
      - The full model: model.md
      - Calibration and validation: explanation/calibration-validation.md
      - Calibration report: validation/calibration.md
      - Validation report: validation/report.md
      - Determinism: explanation/determinism.md
      - How the code is laid out: explanation/architecture.md
      - "Performance: benchmarks": explanation/benchmarks.md
      - "Performance: latency and transports": explanation/latency.md
  - Results:
      - About these pages: results/index.md
      - Training history: results/training-history.md
      - Baselines: results/baselines.md
      - How the tasks came to be: results/task-design.md
      - On a cluster: results/cluster.md
  - Changelog: changelog.md
