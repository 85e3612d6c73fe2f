"""Write docs/options.md from the options schema (a test keeps it in step):

.venv/bin/python -m scripts.options_doc
"""

from pathlib import Path

from challencap_blender.core.pipeline.options import options_markdown

DOC = Path(__file__).resolve().parent.parent / "docs" / "options.md"

if __name__ == "__main__":
    DOC.write_text(options_markdown())
    print(f"wrote {DOC}")
