site_name: pcframework
site_description: Automated rewards from LLM-generated progress functions
docs_dir: docs
strict: true
nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Concepts: concepts.md
  - The progress-program DSL: dsl.md
  - Security of the sandbox: security.md
  - LLMs: llm.md
  - Prompt templates: prompts.md
  - Reward strategies: strategies.md
  - Rounds and diagnoses: rounds.md
  - Writing a domain plugin: writing-a-domain.md
  - Domains:
      - MiniGrid: domains/minigrid.md
      - MuJoCo: domains/mujoco.md
  - Configuration: configuration.md
  - CLI: cli.md
  - Errors: errors.md
  - Benchmarks: benchmarks.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: google
            show_source: false
            members_order: source
            show_signature_annotations: true
