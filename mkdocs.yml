# The documentation site: `pip install -e ".[docs]" && mkdocs build --strict`
# (`mkdocs serve` for a live preview). Every warning is an error; tests/test_docs.py
# builds the site and runs the `>>>` examples of every page.
site_name: agv_torchrl
site_description: Multi-AGV path planning on TorchRL (DDPG, MADDPG, rank-based prioritized replay)
docs_dir: docs
strict: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/weather-sunny
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            filters: ["!^_"]
            show_if_no_docstring: false

nav:
  - Home: index.md
  - Tutorials:
      - 1. Getting started: tutorials/01_getting_started.md
      - 2. The AGV world in your TorchRL code: tutorials/02_agv_world.md
      - 3. Rank-based prioritized replay: tutorials/03_rank_replay.md
      - 4. Sweeps and the paper: tutorials/04_sweeps.md
      - 5. Extending: tutorials/05_extending.md
  - User guide:
      - The AGV world: envs/agv.md
      - Warehouse worlds: envs/warehouse.md
      - Gymnasium, PettingZoo and VMAS-style faces: envs/faces.md
      - Rank-based replay: replay.md
      - Algorithms and metrics: algorithms.md
      - Configuration: configuration.md
      - Results: results.md
      - Reliability: reliability.md
      - Speed: performance.md
      - Architecture: architecture.md
  - API reference:
      - Overview: api/index.md
      - agv_torchrl.envs: api/envs.md
      - agv_torchrl.data: api/data.md
      - agv_torchrl.modules: api/modules.md
      - agv_torchrl.objectives: api/objectives.md
      - agv_torchrl.baselines: api/baselines.md
      - Training and evaluation: api/training.md
      - Configuration schema: api/config.md
      - Reports: api/report.md
