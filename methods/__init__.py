"""Built-in barrier-QP methods.

Installed as the subpackage ``ptzcbf_bench.methods`` (see ``[tool.setuptools]
package-dir`` in ``pyproject.toml``): the folder sits at the top of the repository
as the design card asks, without claiming the import name ``methods`` in a
user's site-packages. Each method registers through the ``ptzcbf_bench.methods``
entry point group, exactly as a third-party plugin would.
"""
