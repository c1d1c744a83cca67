# pre-commit hooks: `pip install pre-commit && pre-commit install` (CI runs the same
# checks from .ci/run). Both use the versions installed by `pip install -e '.[test]'`
# and the configuration in pyproject.toml, so a hook and CI never disagree.
repos:
  - repo: local
    hooks:
      - id: ruff-format
        name: ruff format
        entry: python -m ruff format --force-exclude --check
        language: system
        types_or: [python, pyi]
        files: ^(gcs|tests|tools)/
      - id: ruff
        name: ruff check
        entry: python -m ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(gcs|tests|tools)/
      - id: mypy
        name: mypy gcs
        entry: python -m mypy gcs
        language: system
        types_or: [python, pyi]
        files: ^gcs/
        pass_filenames: false
