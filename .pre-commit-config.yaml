# pre-commit (https://pre-commit.com): `pre-commit install`, then these run on each commit. Local hooks: they use the
# ruff and hil of your environment (pip install ".[test]"), nothing is downloaded.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
      - id: dbc-values
        name: dbc/values.py and dbc/names.py match the DBC
        entry: python -m hil.cli dbc values --check
        language: system
        files: ^(dbc/|hil/tools/dbc_values\.py)
        pass_filenames: false
