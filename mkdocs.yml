site_name: hlm-toolkit
site_description: Probabilistic model checking for verifiable, compositional reinforcement learning
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
nav:
  - Getting started: index.md
  - The model file: model-file.md
  - Commands: commands.md
  - hlm-check: check.md
  - Guarantees: guarantees.md
  - Temporal-logic tasks: tasks.md
  - hlm-train: train.md
  - Your own environment: environments.md
  - The labyrinth: labyrinth.md
  - The 16 rooms (DiRL): rooms.md
  - Reusing subsystems: reuse.md
  - Many cores, many machines: scale-out.md
  - Files from others: trust.md
  - Python API: api.md
  - API reference: reference.md
  - Large models: large-models.md
  - Benchmarks: benchmarks.md
  - Layout: layout.md
  - Glossary: glossary.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
