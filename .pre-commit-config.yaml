# The checks .ci/run makes before the tests, at commit time: `pip install pre-commit`, then
# `pre-commit install`. They run the ruff and mypy of the environment the project is installed
# in (pip install -e '.[test]'), so they need no download.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
