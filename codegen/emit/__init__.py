"""Emitters: CasADi's C export of the laws, jinja2 rendering of templates/, the trajectory table
and the manifest. Entry points: `generate_c(spec, out_dir, desired)` for one controller and
`generate_all(root, sampler)` for the committed examples of generated/."""
from .generate import EXAMPLES, example_spec, generate_all, generate_c, render_files
from .table import Desired

__all__ = ["Desired", "EXAMPLES", "example_spec", "generate_all", "generate_c", "render_files"]
