site_name: pzh
site_description: Lumped-parameter DAE models, simulation and identification of piezohydraulic actuators
docs_dir: docs
# `mkdocs build --strict` (README, "Documentation site"): every warning fails the build
# (a broken link or anchor, a missing API object, a notebook cell that raises)
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default

exclude_docs: |
  scripts/
  hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

hooks:
  - docs/hooks.py  # the notebooks of notebooks/ as pages, in their short form

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocs-jupyter:
      execute: true         # the stored notebooks have no outputs; the figures are made here
      allow_errors: false   # a cell that raises fails the build
      cache: false          # always run against the code as it is
      include: ["*.ipynb"]
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            extensions:
              - docs/hooks.py:DocstringMarkup  # reST roles and bare doctests as Markdown
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true

nav:
  - Tour: index.md
  - Guide:
      - The model: model.md
      - Rig files: rig-format.md
      - Lab files: lab-files.md
      - Input checks: inputs.md
      - Valve modes and pumping: pumping.md
      - Linear analysis: linear.md
      - Numerics: numerics.md
      - Identification: identification.md
      - The thesis's tables: thesis.md
      - Predictions and sweeps: predict.md
      - Architecture: architecture.md
  - Notebooks:
      - Entrained air: notebooks/01_air.ipynb
      - Valve timing: notebooks/02_timing.ipynb
      - Global sensitivity: notebooks/03_sensitivity.ipynb
      - Fit and predict: notebooks/04_fit_and_predict.ipynb
  - Recorded fits:
      - "pzh fit (lab set)": results/lab/report.md
      - "Lab set through an amplifier": results/lab-amplifier/report.md
      - "The thesis's tables": results/thesis-tables/report.md
      - "Case II": results/caseII-default.report.md
  - API reference:
      - api/index.md
      - pzh.units: api/units.md
      - pzh.fluid: api/fluid.md
      - pzh.stack: api/stack.md
      - pzh.rig: api/rig.md
      - pzh.network: api/network.md
      - pzh.model: api/model.md
      - pzh.drives: api/drives.md
      - pzh.valves: api/valves.md
      - pzh.simulate: api/simulate.md
      - pzh.solver: api/solver.md
      - pzh.results: api/results.md
      - pzh.sensitivity: api/sensitivity.md
      - pzh.steady: api/steady.md
      - pzh.files: api/files.md
      - pzh.modal: api/modal.md
      - pzh.fastcall: api/fastcall.md
      - pzh.compiled: api/compiled.md
      - pzh.twostage: api/twostage.md
      - pzh.metrics: api/metrics.md
      - pzh.linear: api/linear.md
      - pzh.io: api/io.md
      - pzh.csvfile: api/csvfile.md
      - pzh.recordings: api/recordings.md
      - pzh.conditioning: api/conditioning.md
      - pzh.schema: api/schema.md
      - pzh.memo: api/memo.md
      - pzh.synth: api/synth.md
      - pzh.identify: api/identify.md
      - pzh.predict: api/predict.md
      - pzh.sweep: api/sweep.md
      - pzh.cli: api/cli.md
