"""A census as a person reads it: the per-object and per-category tables that
`artgen assets census` and a dry run print, and the HTML page a census folder holds
(``index.html``), beside QA's report of a build. Drawn from a census's rows and
category sums (`artgen.builder.census.Census`) alone."""
from __future__ import annotations

import html

from artgen.pictures import html_page

def _plans_text(row: dict) -> str:
    left = len(row.get("unchecked", []))
    if not row["plans"] and not left:
        return "-" if not row["targets"] else "not checked"
    return (f"{sum(p['ok'] for p in row['plans'])}/{len(row['plans'])}"
            + (f" ({left} unchecked)" if left else ""))


def _note(row: dict) -> str:
    if row["status"] == "fatal":
        return row["error"]
    bad = [f"{p['joint']}: {p['why']}" for p in row["plans"] if not p["ok"]]
    opened = [f"{p['joint']} revealed ({', '.join(f'{j}={q}' for j, q in p['held'].items())})"
              for p in row["plans"] if p["ok"] and p.get("held")]
    repairs = f"{len(row['repairs'])} repairs" if row["repairs"] else ""
    left = row.get("unchecked", [])
    late = (f"{len(left)} joints not checked within the object's {row['passes_bound']} "
            "label passes (--object-passes)" if left else "")
    return "; ".join([x for x in [repairs, late, row.get("untargeted", "")] if x]
                     + opened + bad)


MAX_CELL = 32             # characters of a table cell; a longer one is folded or cut
MAX_LISTED = 3            # targets named before a long list is counted


def folded(names: list[str], listed: int = MAX_LISTED) -> str:
    """A list of names as a table cell: all of them when few, else the count and the
    first (``115 joints: joint_0, joint_1, joint_2, ...``)."""
    if not names:
        return "-"
    text = ",".join(names)
    if len(names) <= listed and len(text) <= MAX_CELL:
        return text
    return f"{len(names)} joints: {', '.join(names[:listed])}, ..."


def _cut(text: str, width: int = MAX_CELL) -> str:
    return text if len(text) <= width else text[:width - 3] + "..."


def census_table(census) -> str:
    """The per-object and per-category tables, as `artgen assets census` prints them."""
    head = ("object", "category", "status", "rev", "pri", "cont", "fixed", "targets",
            "planned", "faces", "tex", "MB", "notes")
    lines = [head]
    for r in census.rows:
        j = r["joints"]
        lines.append((_cut(r["id"]), _cut(r["category"] or "?"), r["status"],
                      str(j["revolute"]), str(j["prismatic"]), str(j["continuous"]),
                      str(j["fixed"]), folded(r["targets"]), _plans_text(r), str(r["faces"]),
                      str(r["textures"]), f"{r['bytes'] / 1e6:.1f}", _note(r)[:120]))
    widths = [max(len(line[i]) for line in lines) for i in range(len(head) - 1)]
    text = ["  ".join(c.ljust(w) for c, w in zip(line, widths)) + "  " + line[-1]
            for line in lines]
    text.append("")
    chead = ("category", "objects", "loads", "repaired", "fatal", "rev", "pri", "cont",
             "targets", "planned", "MB")
    clines = [chead]
    for name, c in census.categories.items():
        clines.append((name, str(c["objects"]), str(c["loads"]), str(c["repaired"]),
                       str(c["fatal"]), str(c["joints"]["revolute"]),
                       str(c["joints"]["prismatic"]), str(c["joints"]["continuous"]),
                       str(c["targets"]),
                       f"{c['plannable']}/{c['checked']}" if c["checked"] else "-",
                       f"{c['bytes'] / 1e6:.1f}"))
    cw = [max(len(line[i]) for line in clines) for i in range(len(chead))]
    text += ["  ".join(c.ljust(w) for c, w in zip(line, cw)) for line in clines]
    return "\n".join(text)


def census_page(census, root: str) -> str:
    """The census of the objects under `root` as an HTML page."""
    e = html.escape
    rows = []
    for r in census.rows:
        status = {"loads": "ok", "repaired": "warn", "fatal": "bad"}[r["status"]]
        plans = "".join(f"<li class={'ok' if p['ok'] else 'bad'}>{e(p['joint'])}: "
                        f"{'plannable' if p['ok'] else e(p['why'])}"
                        f"{' (' + e(str(p['held'])) + ')' if p.get('held') else ''}</li>"
                        for p in r["plans"])
        if len(r["plans"]) > MAX_LISTED:       # a keyboard's 115 keys: counted, folded
            ok = sum(p["ok"] for p in r["plans"])
            plans = (f"<details><summary>{len(r['plans'])} joints, {ok} plannable"
                     f"</summary><ul>{plans}</ul></details>")
        else:
            plans = f"<ul>{plans}</ul>"
        repairs = "".join(f"<li>{e(w)}</li>" for w in r["repairs"][:20])
        j = r["joints"]
        rows.append(
            f"<tr><td>{e(r['id'])}</td><td>{e(r['category'] or '?')}</td>"
            f"<td class={status}>{r['status']}{'<br>' + e(r['error']) if r['error'] else ''}"
            f"</td><td>{j['revolute']}/{j['prismatic']}/{j['continuous']}/{j['fixed']}</td>"
            f"<td>{plans}</td><td>{r['faces']}</td><td>{r['textures']}</td>"
            f"<td>{r['bytes'] / 1e6:.1f}</td><td><ul>{repairs}</ul></td></tr>")
    cats = "".join(
        f"<tr><td>{e(name)}</td><td>{c['objects']}</td><td>{c['loads']}</td>"
        f"<td>{c['repaired']}</td><td>{c['fatal']}</td><td>{c['targets']}</td>"
        f"<td>{c['plannable']}/{c['checked']}</td><td>{c['bytes'] / 1e6:.1f}</td></tr>"
        for name, c in census.categories.items())
    return html_page("artgen census", f"""<h1>Census of {e(root)}</h1>
<table><tr><th>category</th><th>objects</th><th>loads</th><th>repaired</th><th>fatal</th>
<th>targets</th><th>plannable</th><th>MB</th></tr>{cats}</table>
<h2>Objects</h2>
<table><tr><th>object</th><th>category</th><th>status</th><th>rev/pri/cont/fixed</th>
<th>target joints</th><th>faces</th><th>textures</th><th>MB</th><th>repairs</th></tr>
{''.join(rows)}</table>
""")

