# pre-commit install   (then every commit runs these; `pre-commit run --all-files` by hand)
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
