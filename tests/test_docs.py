"""The generated docs pages match the code's tables (levels, units, terrain, grammar)."""

from docs.gen_tables import main as gen_tables


def test_generated_pages_are_up_to_date() -> None:
    assert gen_tables(["--check"]) == 0, "run `python -m docs.gen_tables` and commit the pages"
