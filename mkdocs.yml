site_name: sb3-iobc
site_description: Curriculum Interleaved Online Behavior Cloning for Stable-Baselines3
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
nav:
  - Home: index.md
  - Installation: installation.md
  - The method: method.md
  - The simulation:
      - Overview: environment.md
      - Levels, units, terrain: levels.md
      - Command language: grammar.md
      - Guides: guides.md
  - The algorithm:
      - IOBCRecurrentPPO: algorithm.md
      - Token policy: policy.md
      - Curriculum: curriculum.md
  - Running experiments:
      - Zoo, CLI and TensorBoard: zoo.md
      - Results: results.md
      - Benchmarks: benchmarks.md
