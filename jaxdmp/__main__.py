"""`python -m jaxdmp`: the `jaxdmp` command line (see `jaxdmp.cli`)."""

from jaxdmp.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
