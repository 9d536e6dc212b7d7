"""Built-in plugins, loaded through the ``vln`` entry-point group like any third-party package."""
