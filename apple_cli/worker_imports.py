"""What the process pool's server imports before it forks the workers (see
:func:`apple_cli.batch.run_batch`): Open3D, which the toolkit imports only where it is needed
but which takes about a second, when it loads.

Open3D fails to load on a machine without a system library it links (libusb-1.0-0): the
forkserver catches only ImportError from a module it preloads, and the OSError that Open3D
raises then ended the server, so every batch with ``--jobs`` ended in ``Aborted!``, ``detect``
too, which never needs Open3D. Here the failure is left for the work that needs Open3D to
report (:func:`apple_cli.errors.import_open3d`).
"""

try:
    import open3d  # noqa: F401
except (ImportError, OSError):
    pass
