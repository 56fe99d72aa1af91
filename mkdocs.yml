# The documentation site: `pip install -e '.[docs]'`, then `mkdocs serve` (or `mkdocs build --strict --site-dir DIR`).
# Dataset pages, environment pages and the command-line reference are built from the repository's own files by
# docs/hooks/site.py; tests/test_docs.py runs every Python example of docs/*.md.
site_name: ma-offline-envs
site_description: Offline multi-agent RL environments, datasets by ID and learners (CAST-BCQ and baselines).
docs_dir: docs
exclude_docs: |
  hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks/site.py

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_root_heading: true
            show_source: false
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  nav:
    omitted_files: info
  links:
    not_found: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Environments:
      - environments/index.md
      - Cliff navigation: environments/cliff-nav.md
      - Multi-agent MuJoCo: environments/mamujoco.md
      - SMAX: environments/smax.md
  - Datasets:
      - datasets/index.md
      - Grid world: datasets/grid-world.md
      - Multi-agent MuJoCo: datasets/mamujoco.md
      - SMAX: datasets/smax.md
      - Make your own dataset: make-your-own-dataset.md
      - Recipes and behavior policies: repo/datasets/README.md
      - OG-MARL's datasets: og-marl.md
  - Learners:
      - learners/index.md
      - The plug-in contract: repo/learners/CONTRACT.md
      - Where they differ from the paper: repo/learners/README.md
  - Command line: cli.md
  - Reproducing the paper: reproducing.md
  - Benchmarks and results: benchmarks.md
  - Safety: security.md
  - API reference:
      - ma_offline_envs: api/ma_offline_envs.md
      - learners: api/learners.md
