# pre-commit install   (installs both hooks below; `pre-commit run --all-files` by hand)
default_install_hook_types: [pre-commit, commit-msg]
default_stages: [pre-commit]
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
      - id: ruff-format
        args: [--check]
  - repo: local
    hooks:
      - id: mypy
        name: mypy
        # the project's own environment: mypy needs the installed dependencies' types
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
      - id: commit-subject
        name: "commit subject: 'area: what changed', at most 72 characters"
        entry: python tools/commit_msg.py
        language: system
        stages: [commit-msg]
