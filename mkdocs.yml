# The documentation site: `mkdocs serve` (local preview), `mkdocs build --strict` (what
# tests/test_docs.py runs). mkdocs-material + mkdocstrings, as diffrax, optimistix and
# equinox use: the reference is generated from the docstrings the code carries.
site_name: jaxtrack
site_description: A differentiable simulator of a high-speed train on a slab track with uneven subgrade settlement
repo_name: jaxtrack
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - The model: model.md
  - Validation: validation.md
  - Gradients and sweeps: sweeps.md
  - Inverse solver: inverse.md
  - Line runs and the line scan: scan.md
  - Benchmarks: benchmarks.md
  - Extending jaxtrack: extending.md
  - API reference: api.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # types live in the annotations (and units in the text); a documented
              # parameter the signature lacks still fails the strict build
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 2
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]
