site_name: legibml
site_description: >-
  Arrange shared human-robot workspaces and AR barriers so that a person's motion reveals their goal early;
  learned human motion models and an online goal predictor.
docs_dir: docs
# The home page is README.md and "Benchmark results" is benchmarks/RESULTS.md, added by the hooks.
hooks:
  - scripts/mkdocs_hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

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
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_root_heading: true
            show_source: false
            members_order: source
            merge_init_into_class: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Searching layouts and barriers: search.md
  - Models and training: models.md
  - Online goal prediction: prediction.md
  - AR export and the viewer: ar.md
  - Simulated studies: studies.md
  - Scene files: scene-format.md
  - Architecture: architecture.md
  - Benchmark results: results.md
  - API reference:
      - api/index.md
      - api/scene.md
      - api/human.md
      - api/legibility.md
      - api/search.md
      - api/training.md
      - api/datasets.md
      - api/prediction.md
      - api/study.md
      - api/ar.md
      - api/utilities.md
