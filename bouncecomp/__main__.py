"""`python -m bouncecomp ...`: the same command line as the `bouncecomp` script."""
from .cli import main

main()
