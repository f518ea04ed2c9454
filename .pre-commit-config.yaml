# The same checks as .ci/run, with the tools installed by `pip install -e ".[lint]"` (local hooks:
# nothing is downloaded, so it works offline). Install once with `pre-commit install`.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (files and strictness from pyproject.toml)
        entry: mypy
        language: system
        # a bare `mypy` checks the configured `files` as a whole, as CI does, not only the staged ones
        pass_filenames: false
        always_run: true
