"""The ``neckjax`` command line: :mod:`.main` parses and dispatches to :mod:`.commands`."""
