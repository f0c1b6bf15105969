site_name: jaxquat
site_description: Differentiable 3D rotations for JAX
repo_url: ""
theme:
  name: readthedocs
docs_dir: docs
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
plugins:
  - search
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
