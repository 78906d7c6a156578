site_name: gtrac-id
site_description: Validation and system identification of the AMX G-trac tractor's digital twin from ISOBUS CAN logs
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
  navigation_depth: 3
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
nav:
  - Home: index.md
  - Install: install.md
  - Commands:
      - decode: commands/decode.md
      - simulate: commands/simulate.md
      - metrics: commands/metrics.md
      - compare: commands/compare.md
      - fit: commands/fit.md
      - report: commands/report.md
      - export: commands/export.md
      - twin, drive, record: commands/twin.md
  - File formats and schemas: formats.md
  - The model: model.md
  - Positions and smoothing: analysis.md
  - "The fit: method and figures": fit.md
  - The twin on a live bus: twin.md
  - Many logs: parallel.md
  - Outputs, errors, hostile input: outputs.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
