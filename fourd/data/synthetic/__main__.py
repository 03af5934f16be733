"""``python -m fourd.data.synthetic``: see :func:`fourd.data.synthetic.cli.main`."""

from fourd.data.synthetic.cli import main

if __name__ == "__main__":
    main()
