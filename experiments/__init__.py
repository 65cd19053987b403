"""Experiments reproducing the seed paper's section IV (Figs. 4-10, Table I) and new ones.

Each module runs as `python -m experiments.NAME --out DIR [--quick]` (or
`jaxdmp experiment NAME`) and writes PNG figures and a `NAME.json` of numbers into DIR (a
module's `RESULT_JSON` names another file). The list of experiments is `jaxdmp.cli`'s
`EXPERIMENTS` (`jaxdmp experiment all` runs them all); a module's `HEADLINES` are the numbers
`python -m experiments.check` compares with its committed results.
"""
