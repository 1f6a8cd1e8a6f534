# Docs site: `pip install -e ".[docs]" && mkdocs build --strict` (or `mkdocs serve`); CI builds it with --strict.
site_name: safe-envs
site_description: Gymnasium safety-critical control environments with CBF-QP safety shields
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  /_ext/
hooks:
  - docs/_ext/links.py
  - docs/_ext/mathjax_assets.py  # MathJax served from the site (offline), from the docs extra

theme:
  name: material
  # no web fonts: Material's default loads Roboto from Google Fonts; the system fonts work offline
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Gallery: gallery.md
  - Design: design.md
  - Shield guide: shields.md
  - Learning shields: learning.md
  - Dynamics GP and switching systems: learning_switching.md
  - RL under the shield: rl_benchmark.md
  - Environments:
      - ACC: envs/acc.md
      - Tractor-trailer: envs/tractor_trailer.md
      - Active suspension: envs/suspension.md
      - Quadrotor: envs/quadrotor.md
  - How-to:
      - Add an env / shield your own env: howto/add_env.md
      - Shield your own env, step by step: howto/own_env.md
      - Add a QP backend: howto/add_backend.md
      - Evaluate a shield under any policy: howto/evaluate_any_policy.md
      - Evaluate on Ray, sweep with Tune: howto/ray.md
      - SB3 on batched, shielded envs: howto/sb3_vector.md
      - Train RL on your own env: howto/train_own_env.md
      - Measure speed: howto/benchmarks.md
  - API reference:
      - Overview: api/index.md
      - shields: api/shields.md
      - shields.wrappers: api/wrappers.md
      - shields.backends: api/backends.md
      - shields.learning: api/learning.md
      - safe_envs: api/safe_envs.md
      - safe_envs.core: api/core.md
      - Env families: api/envs.md
      - safe_envs.evaluation: api/evaluation.md
      - agents: api/agents.md
  - Contributing: contributing.md
  - Changelog: changelog.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences

# MathJax 3 from the site itself (docs/_ext/mathjax_assets.py copies it from the installed package;
# its fonts load from beside it): every formula also renders offline. Display maths needs its `$$`
# block set off by blank lines (pymdownx.arithmatex); `python -m scripts.check_site site` checks both.
extra_javascript:
  - js/mathjax.js
  - js/mathjax/tex-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/_ext/griffe_docstrings.py:ProjectDocstrings
            docstring_style: google
            docstring_options:
              # "Q, P, R: weights" documents several parameters in one entry
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
