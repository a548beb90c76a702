# The documentation site: `mkdocs build --strict` (part of the README's test command) fails on a
# broken link, a missing anchor, a page left out of the navigation or a docstring the API
# reference cannot render. `mkdocs serve` shows it at http://127.0.0.1:8000 while you edit.
site_name: mdcsan
site_description: Spiking actor networks (MDC-SAN, PopSAN, ILC-SAN, DAN, Pop-DAN) trained with TD3, DDPG or SAC on Gymnasium MuJoCo, many seeds at once
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Install: install.md
  - Training: training.md
  - Algorithms:
      - TD3: algorithms/td3.md
      - DDPG: algorithms/ddpg.md
      - SAC: algorithms/sac.md
  - Reproducing the paper: reproducing.md
  - Running on a cluster: cluster.md
  - Report, figures and energy: report.md
  - Resume and faults: resume.md
  - Python API: api.md
  - NIR export: nir.md
  - GPU: gpu.md
  - Command-line reference: cli.md
  - Design notes: design.md
  - Source layout: architecture.md
  - Contributing: contributing.md
  - Glossary: glossary.md
  - Changelog: changelog.md

markdown_extensions:
  - admonition
  - tables
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            show_if_no_docstring: false

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn
