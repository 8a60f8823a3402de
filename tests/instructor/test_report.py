"""The report of the whole assignment (instructor tree; needs every problem solved)."""
import re

from aerial_mobility.course import experiments as ex
from aerial_mobility.course import report


def test_report_has_every_question_in_order(tmp_path):
    out = report.build_report(2, tmp_path / "REPORT.md", progress=open("/dev/null", "w"))
    text = out.read_text()
    headings = re.findall(r"^## `(\S+) (\d)`", text, flags=re.M)
    assert headings == [("2d.py", "1"), ("2d.py", "2"), ("2d.py", "3"), ("2d.py", "4"),
                        ("2d.py", "5"), ("quadrotor.py", "1"), ("quadrotor.py", "2"),
                        ("quadrotor.py", "3")]
    for q in (2, 3, 4, 5):
        for r in ex.all_runs_2d(q):
            assert f"| {r.variant} |" in text
    links = re.findall(r"\]\((report/[^)]+\.png)\)", text)
    assert len(links) == 37
    assert all((tmp_path / link).exists() for link in links)
    assert "0.31243824161106704" in text                  # the 2D printout is included
