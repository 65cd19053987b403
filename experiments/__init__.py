"""Experiments reproducing the seed paper's section IV (Figs. 4-10, Table I) and new ones.

Each module runs as `python -m experiments.NAME --out DIR [--quick]` (or
`jaxdmp experiment NAME`) and writes PNG figures and a `NAME.json` of numbers into DIR.
"""

NAMES = ("fig4_gamma", "fig5_field", "fig6_7_paths", "fig8_10_dual", "ee_vs_whole_arm",
         "moving_goal", "table1")
