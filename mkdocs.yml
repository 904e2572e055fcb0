# The documentation site: `pip install -e '.[docs]'`, then `mkdocs serve` (live) or
# `mkdocs build --strict` (into site/, warnings are errors; CI runs it). Builds offline: no fonts,
# no social cards, nothing fetched at build time; the built site also works from file:// (offline plugin).
site_name: allanflow
site_description: Noise of MEMS accelerometers and gyros, from the raw log to the IEEE 952/1293 terms with 95 % intervals
repo_name: allanflow
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  *.py
  hooks/
  screenshots.json

theme:
  name: material
  font: false # no request to a font service: the system's fonts
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

hooks:
  - docs/hooks/config_reference.py
  - docs/hooks/rst_roles.py

plugins:
  - search
  - offline
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [workflow]
          options:
            docstring_style: numpy
            docstring_options:
              warn_missing_types: false # the signature's annotations give the types
            docstring_section_style: table
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_root_toc_entry: false
            show_signature_annotations: true
            separate_signature: true
            show_symbol_type_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Usage:
      - Getting started: usage/getting-started.md
      - Sessions and formats: usage/sessions-and-formats.md
      - Configuration reference: usage/configuration.md
      - Outputs and schemas: usage/outputs.md
      - The cluster: usage/cluster.md
      - Troubleshooting: usage/troubleshooting.md
  - Method:
      - The fit: method/fit.md
      - Real recordings: method/real-recordings.md
      - The study's Table 2, replayed: method/study.md
      - Units: method/units.md
      - Limitations: method/limitations.md
      - References: method/references.md
  - API reference:
      - api/index.md
      - allanflow.stats.allan: api/stats.allan.md
      - allanflow.stats.confidence: api/stats.confidence.md
      - allanflow.stats.fit: api/stats.fit.md
      - allanflow.stats.spectrum: api/stats.spectrum.md
      - allanflow.stats.simulate: api/stats.simulate.md
      - allanflow.study.recordings: api/study.recordings.md
      - allanflow.ingest.raw_logs: api/ingest.raw_logs.md
      - allanflow.qc.checks: api/qc.checks.md
      - allanflow.qc.trim: api/qc.trim.md
      - allanflow.export.estimators: api/export.estimators.md
  - Performance: performance.md
  - Development:
      - development/index.md
      - An upstream Snakemake report: development/upstream-snakemake.md
      - An upstream SLURM plugin report: development/upstream-slurm-plugin.md
      - An upstream polars report: development/upstream-polars-csv.md
      - Changelog: changelog.md
