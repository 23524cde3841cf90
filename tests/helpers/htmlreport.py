"""Readers of what the HTML report embeds (pipeline/htmlreport.py)."""
from __future__ import annotations

import json
import re


def embedded_records(page: str) -> list[dict]:
    """The JSON-lines records of a report page."""
    m = re.search(r'<script type="application/x-ndjson" id="rotclean-records">\n(.*?)\n</script>',
                  page, re.S)
    assert m, "no embedded records"
    return [json.loads(line) for line in m.group(1).split("\n") if line.strip()]


def embedded_samples(page: str) -> list[dict]:
    """The curve-sample lines of a report page (one ``{channel index: samples}`` per record)."""
    m = re.search(r'id="rotclean-samples">\n(.*?)\n</script>', page, re.S)
    assert m, "no embedded samples"
    return [json.loads(line) for line in m.group(1).split("\n")]


def embedded_meta(page: str) -> dict:
    m = re.search(r'id="rotclean-meta">(.*?)</script>', page)
    assert m, "no embedded meta"
    return json.loads(m.group(1))
