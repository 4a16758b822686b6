"""A reader of OMPL benchmark logs into OMPL's SQLite schema, step for step as OMPL's
``ompl_benchmark_statistics.py`` reads them (its ``readBenchmarkLog``): the optional version
line, the experiment and its properties, host, date, the setup and optional CPU blocks, seed,
limits, runs, total time, enums, then each planner's settings, typed run properties, runs and
optional progress data. It fails where that script would (a missing token, a bad count)."""

import sqlite3


class _Lines:
    def __init__(self, path):
        self.lines = open(path).read().split("\n")
        self.i = 0

    def peek(self):
        return self.lines[self.i]

    def next(self):
        line = self.lines[self.i]
        self.i += 1
        return line


def _value(lines, index, expected, required=True):
    tokens = lines.peek().split()
    if all(0 <= (k if k >= 0 else len(tokens) + k) < len(tokens) and tokens[k] == v
           for k, v in expected.items()):
        lines.next()
        return tokens[index]
    if required:
        raise ValueError(f"line {lines.i + 1}: expected {expected}, got {lines.peek()!r}")
    return None


def _multiline(lines, required=True):
    if not lines.peek().startswith("<<<|"):
        if required:
            raise ValueError(f"line {lines.i + 1}: expected <<<|")
        return None
    lines.next()
    out = ""
    while not lines.peek().startswith("|>>>"):
        out += lines.next() + "\n"
    lines.next()
    return out


def _data(x):
    return None if not x or x in ("nan", "inf") else x


def _columns(c, f, table, names, n):
    """Read ``n`` typed property lines, add the missing columns to ``table``; returns the
    column names and the INSERT statement."""
    cols = [r[1] for r in c.execute(f"PRAGMA table_info({table})")]
    names = list(names)
    for _ in range(n):
        field = f.next().split()
        name = "_".join(field[:-1])
        if name not in cols:
            c.execute(f"ALTER TABLE {table} ADD {name} {field[-1]}")
        names.append(name)
    return names, (f"INSERT INTO {table} ({','.join(names)}) VALUES "
                   f"({','.join('?' * len(names))})")


def read_logs(db, paths):
    """Parse OMPL benchmark logs into the SQLite database ``db``; returns the connection."""
    conn = sqlite3.connect(db)
    c = conn.cursor()
    c.executescript("""
        CREATE TABLE IF NOT EXISTS experiments (id INTEGER PRIMARY KEY AUTOINCREMENT,
            name VARCHAR(512), totaltime REAL, timelimit REAL, memorylimit REAL,
            runcount INTEGER, version VARCHAR(128), hostname VARCHAR(1024), cpuinfo TEXT,
            date DATETIME, seed VARCHAR(24), setup TEXT);
        CREATE TABLE IF NOT EXISTS plannerConfigs (id INTEGER PRIMARY KEY AUTOINCREMENT,
            name VARCHAR(512) NOT NULL, settings TEXT);
        CREATE TABLE IF NOT EXISTS enums (name VARCHAR(512), value INTEGER, description TEXT,
            PRIMARY KEY (name, value));
        CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY AUTOINCREMENT,
            experimentid INTEGER, plannerid INTEGER);
        CREATE TABLE IF NOT EXISTS progress (runid INTEGER, time REAL,
            PRIMARY KEY (runid, time));""")
    for path in paths:
        f = _Lines(path)
        first = f.peek().split()
        version = "OMPL 0.0.0"
        if len(first) > 1 and first[1] == "version":
            version = f"{first[0]} {first[-1]}"
            f.next()
        name = _value(f, -1, {0: "Experiment"})
        n_props = int(_value(f, 0, {-2: "experiment", -1: "properties"}, False) or 0)
        props = {}
        for _ in range(n_props):
            entry = f.next().strip().split(" = ")
            name_type = entry[0].split(" ")
            props["".join(name_type[:-1]).replace("-", "_")] = (entry[1], name_type[-1])
        cols = [r[1] for r in c.execute("PRAGMA table_info(experiments)")]
        for k in sorted(props):
            if k not in cols:
                c.execute(f"ALTER TABLE experiments ADD {k} {props[k][1]}")
        host = _value(f, -1, {0: "Running"})
        line = f.next()
        assert line.startswith("Starting"), line
        date = " ".join(line.split()[2:])
        setup = _multiline(f)
        cpuinfo = _multiline(f, required=False)
        seed = _value(f, 0, {-2: "random", -1: "seed"})
        timelimit = float(_value(f, 0, {-3: "seconds", -2: "per", -1: "run"}))
        memorylimit = float(_value(f, 0, {-3: "MB", -2: "per", -1: "run"}))
        runcount = _value(f, 0, {-3: "runs", -2: "per", -1: "planner"}, False)
        runcount = -1 if runcount is None else int(runcount)
        total = float(_value(f, 0, {-3: "collect", -2: "the", -1: "data"}))
        n_enums = int(_value(f, 0, {-2: "enum"}, False) or 0)
        for _ in range(n_enums):
            enum = f.next().split("|")
            if c.execute("SELECT * FROM enums WHERE name IS ?", (enum[0],)).fetchone() is None:
                for j, desc in enumerate(enum[1:]):
                    c.execute("INSERT INTO enums VALUES (?,?,?)", (enum[0], j, desc))
        names = ["name", "totaltime", "timelimit", "memorylimit", "runcount", "version",
                 "hostname", "cpuinfo", "date", "seed", "setup"] + list(props)
        values = [name, total, timelimit, memorylimit, runcount, version, host, cpuinfo, date,
                  seed, setup] + [v for v, _ in props.values()]
        c.execute(f"INSERT INTO experiments ({','.join(names)}) VALUES "
                  f"({','.join('?' * len(values))})", values)
        exp_id = c.lastrowid
        n_planners = int(_value(f, 0, {-1: "planners"}))
        for _ in range(n_planners):
            planner = f.next()
            n_common = int(f.next().split()[0])
            settings = "".join(f.next() + "\n;" for _ in range(n_common))
            row = c.execute("SELECT id FROM plannerConfigs WHERE name=? AND settings=?",
                            (planner, settings)).fetchone()
            if row is None:
                c.execute("INSERT INTO plannerConfigs VALUES (?,?,?)", (None, planner, settings))
                planner_id = c.lastrowid
            else:
                planner_id = row[0]
            prop_names, insert = _columns(c, f, "runs", ["experimentid", "plannerid"],
                                          int(f.next().split()[0]))
            run_ids = []
            for _ in range(int(f.next().split()[0])):
                vals = [exp_id, planner_id] + [_data(x) for x in f.next().split("; ")[:-1]]
                assert len(vals) == len(prop_names), (planner, vals)
                c.execute(insert, vals)
                run_ids.append(c.lastrowid)
            line = f.next().strip()
            if line != ".":
                names, insert = _columns(c, f, "progress", ["runid"], int(line.split()[0]))
                for j in range(int(f.next().split()[0])):
                    for sample in f.next().split(";")[:-1]:
                        vals = [run_ids[j]] + [_data(x) for x in sample.split(",")[:-1]]
                        assert len(vals) == len(names), vals
                        c.execute(insert, vals)
                assert f.next().strip() == "."
    conn.commit()
    return conn
