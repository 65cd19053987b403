# The documentation site: `make docs` (mkdocs build --strict -d out/site); the API reference
# is generated from the docstrings by mkdocstrings (static analysis with griffe: the optional
# extras' modules need not import). Warnings are errors; tests/test_docs.py builds it too.
site_name: jaxdmp
site_description: Differentiable, batched, jit-compiled JAX kernels for robot-arm collision avoidance
docs_dir: docs
strict: true
theme:
  name: mkdocs
  navigation_depth: 3
nav:
  - Home: index.md
  - Design notes:
      - Tuning: tuning.md
      - Joint-space DMPs: joint_space.md
      - Orientation DMPs and pose tracking: orientation.md
      - Shapes beyond capsules: shapes.md
      - Performance on XLA:CPU: performance.md
  - API reference:
      - jaxdmp (top level): api/index.md
      - Geometry and kinematics:
          - geometry: api/geometry.md
          - boxes: api/boxes.md
          - superquadrics: api/superquadrics.md
          - point_clouds: api/point_clouds.md
          - solids: api/solids.md
          - kinematics: api/kinematics.md
          - urdf: api/urdf.md
          - robots: api/robots.md
          - arm: api/arm.md
          - world (obstacles): api/world.md
          - monitor: api/monitor.md
      - DMPs and control:
          - dmp: api/dmp.md
          - orientation: api/orientation.md
          - field: api/field.md
          - volumetric: api/volumetric.md
          - safety: api/safety.md
          - qp: api/qp.md
          - control: api/control.md
          - controller: api/controller.md
          - rollout: api/rollout.md
      - Studies:
          - scenarios: api/scenarios.md
          - scene_report: api/scene_report.md
          - metrics: api/metrics.md
          - tuning: api/tuning.md
          - shipped: api/shipped.md
          - seed (the paper's numbers): api/seed.md
          - sharding: api/sharding.md
      - Optional extras:
          - mujoco: api/mujoco.md
          - viz: api/viz.md
          - plots: api/plots.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # Shapes and units are in the descriptions; jaxtyping annotations will follow.
              warn_missing_types: false
            docstring_section_style: table
            filters: public
            members_order: [__all__, source]
            heading_level: 1
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_symbol_type_heading: true
markdown_extensions:
  - toc:
      permalink: true
  - admonition
