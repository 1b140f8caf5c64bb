# Read the Docs: the site of docs/ (Sphinx + MyST + Furo), built as CI and tests/test_docs.py
# build it: python -m sphinx -W --keep-going -b html docs docs/_build/html
version: 2

build:
  os: ubuntu-24.04
  tools:
    python: "3.11"
  # `pip install .` compiles the C++ kernel (sar_gym._core) with the image's C++ compiler;
  # scikit-build-core fetches CMake and Ninja from PyPI when the image has none.
  jobs:
    pre_install:
      # Nothing the docs build imports needs torch (`import sar_gym` does not; autodoc mocks
      # stable-baselines3, torch, PettingZoo and pygame when absent), so `.[docs]` suffices.
      # Should an extra with torch ever be added below, install the CPU wheel first, as the
      # README does: a bare torch requirement pulls a multi-GB CUDA build.
      - python -m pip install --upgrade pip

python:
  install:
    - method: pip
      path: .
      extra_requirements:
        - docs

sphinx:
  configuration: docs/conf.py
  builder: html
  fail_on_warning: true
