site_name: activesolid_jax
site_description: A JAX-differentiable simulator of active solids
strict: true
use_directory_urls: false  # notebook pages sit beside notebooks/figures, which their images link to
nav:
  - Home: index.md
  - Concepts: concepts.md
  - Conventions and units: conventions.md
  - Theory notes: theory.md
  - Command line: cli.md
  - Sweeps on a Dask cluster: distributed.md
  - Notebooks:
      - Rectangular foam (torus statics): notebooks/torus_rectangular_foam.ipynb
      - Disk statics: notebooks/disk_statics.ipynb
      - QC flow and convergent extension: notebooks/qc_flow_convergent_extension.ipynb
      - Inverse design and flow inference: notebooks/inverse_design.ipynb
      - Parameter sweep: notebooks/parameter_sweep.ipynb
      - Inference from cell tracks: notebooks/track_inference.ipynb
      - Cells and continuum: notebooks/cells_and_continuum.ipynb
  - API reference: api.md
theme:
  name: mkdocs
plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["*.ipynb"]
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 3
not_in_nav: |
  notebooks/README.md
