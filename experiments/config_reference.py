"""Write docs/config.md, the table of every config key, from the schema.

python experiments/config_reference.py
"""

from pathlib import Path

from ara_jax.config.reference import reference_markdown

if __name__ == "__main__":
    out = Path(__file__).resolve().parents[1] / "docs" / "config.md"
    out.write_text(reference_markdown())
    print(f"wrote {out}")
