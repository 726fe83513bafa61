"""``python -m apple_cli`` runs the command line."""

from apple_cli.cli import main

if __name__ == "__main__":
    main()
