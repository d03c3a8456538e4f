# The checks CI runs, as local hooks: they use the tools of the active environment
# (pip install -e '.[test]'), so pre-commit needs no network to fetch hook repositories.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
        files: ^(pipeline|tests)/  # as `ruff check pipeline tests` (docs/ is not linted)
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check
        language: system
        types: [python]
        files: ^(pipeline|tests)/
      - id: mypy
        name: mypy
        # the files and settings are those of [tool.mypy] in pyproject.toml: the whole package,
        # not only the staged files (a change in one module can break another's types)
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
      - id: lint-imports
        name: lint-imports (the layers of docs/design.md section 1)
        entry: lint-imports
        language: system
        pass_filenames: false
        types: [python]
