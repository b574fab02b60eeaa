# The documentation site: `make docs` builds it into site/ (offline, --strict), from docs/ and the
# docstrings (mkdocstrings-python reads the source; nothing is imported).
site_name: ara-jax
site_description: Adaptive robust control of an aerial robot arm, in JAX
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false  # site/ opens from the file system, no server needed

theme:
  name: material
  font: false  # the system's fonts: the site loads nothing from outside
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      primary: white
      accent: amber
      toggle: {icon: material/weather-night, name: Dark mode}
    - scheme: slate
      primary: black
      accent: amber
      toggle: {icon: material/weather-sunny, name: Light mode}

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - toc:
      permalink: "¤"
      toc_depth: 3

plugins:
  - search
  - offline  # search works on site/ opened from the file system (material's plugin)
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_if_no_docstring: false
            members_order: source
            heading_level: 3
            docstring_style: sphinx
            filters: ["!^_"]

hooks:
  - docs/_hooks/offline.py
  - docs/_hooks/roles.py
exclude_docs: |
  _hooks/

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Start:
      - index.md
      - The command line: cli.md
      - From Python: python.md
      - Configuration keys: config.md
  - The model:
      - The paper, equation by equation: paper.md
      - Reproducing section 7: reproduction.md
      - Precision: precision.md
  - Controllers:
      - Actuators and sensors: actuator.md
      - A learned basis: learned.md
      - How to add a controller kind: howto_controller.md
      - How to add a metric: howto_metric.md
      - How to add a base kind: howto_base.md
      - How to add a basis: howto_basis.md
  - Sweeps:
      - sweeps.md
      - Benchmarks: benchmarks.md
  - Tuning:
      - The plant from its logs: identify.md
      - The command: tuning_guide.md
      - Methods compared: tuning.md
  - The whole robot: free_flight.md
  - Firmware: firmware.md
  - Reference:
      - Architecture: architecture.md
      - Development: development.md
      - "API: ara_jax": api/index.md
      - "API: model": api/model.md
      - "API: control": api/control.md
      - "API: sim": api/sim.md
      - "API: config": api/config.md
      - "API: batch and tune": api/batch_tune.md
      - "API: io": api/io.md
      - "API: app": api/app.md
