"""Entry points behind the ``multipick`` command."""
