site_name: jaxquat
site_description: Differentiable 3D rotations for JAX
repo_url: ""
theme:
  name: readthedocs
# The tests build from a copy of docs/ that holds the already executed notebooks
# (tests/test_docs_build.py); a plain `mkdocs build` uses docs/ itself.
docs_dir: !ENV [JAXQUAT_DOCS_DIR, docs]
strict: true
nav:
  - Home: index.md
  - Conventions: conventions.md
  - API reference:
      - Algebra: api/algebra.md
      - Exp, log, slerp: api/slerp.md
      - Conversions: api/conversions.md
      - Representations for learning: api/representations.md
      - Sampling, averaging, interpolation: api/interpolation.md
      - Losses: api/losses.md
      - Manifold optimisation: api/manifold.md
      - Fitting: api/fit.md
      - Rigid poses: api/pose.md
      - Trajectory files: api/io.md
      - Trajectory metrics: api/metrics.md
      - Host memory (CPU): api/host.md
  - Notebooks:
      - Quaternions: notebooks/01_quaternions.ipynb
      - Safe gradients: notebooks/02_safe_gradients.ipynb
      - Fitting poses: notebooks/03_pose_fitting.ipynb
      - Fitting trajectories: notebooks/04_trajectory_fitting.ipynb
      - Scale: notebooks/05_scale.ipynb
      - Poses and trajectories: notebooks/06_poses_and_trajectories.ipynb
plugins:
  - search
  # The notebooks (docs/notebooks is a link to ../notebooks, committed without outputs) are
  # rendered with their outputs. A plain `mkdocs build` executes them (a few minutes; results are
  # cached in .cache/mkdocs-jupyter by content). The test suite already executes every notebook
  # once (tests/notebook_runs.py), so its docs build renders those executed copies and sets
  # JAXQUAT_DOCS_EXECUTE=false instead of running each notebook a second time.
  - mkdocs-jupyter:
      include: ["*.ipynb"]  # not the default *.py: docs/make_figures.py is a script, not a page
      execute: !ENV [JAXQUAT_DOCS_EXECUTE, true]
      cache: !ENV [JAXQUAT_DOCS_EXECUTE, true]
      allow_errors: false
      include_source: true  # a download link to the .ipynb beside each page
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false  # shapes are in the text; jaxtyping annotates most signatures
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            separate_signature: true
            show_signature_annotations: false
            members_order: source
markdown_extensions:
  - tables
  - toc:
      permalink: true
