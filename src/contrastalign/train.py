"""``python -m contrastalign.train`` (for torchrun): the same as ``contrastalign-train``."""

from contrastalign.cli.train import main

if __name__ == "__main__":
    main()
