"""Runs in the grader (root or the instructor): the class, from the export to the report.

Discover the submissions, keep every stored grade the cache may keep, decide here what
needs no code run (no folder, ambiguous files), grade the rest on the pool, write the
gradebook as each grade arrives and the report at the end.
"""
from pathlib import Path

from . import cache, job
from .gradebook import write_grades
from .pool import Pool
from .report import progress, write_report
from .submissions import ClassError, discover

RESULTS = "results.json"
WORK = ".work"                     # DIR/.work: the workers' logs


def grade_class(submissions, out, workers=1, hidden=None, force=False,
                time_limit=job.DEFAULT_TIME_LIMIT, test_time_limit=None, fork_server=True,
                unisolated=False, secret_file=None):
    """Grade every submission under ``submissions`` into ``out``; returns (subs, records)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ClassError(f"--out {out} is not a directory")
    subs = discover(submissions, out)
    if hidden is not None:
        hidden = Path(hidden).resolve()
        if not hidden.is_dir() or not any(hidden.glob("test_*.py")):
            raise ClassError(f"{hidden} holds no hidden tests (test_*.py)")
    secret_at = cache.secret_path(secret_file)
    secret = cache.load_secret(secret_at, out)
    out.mkdir(parents=True, exist_ok=True)
    (out / WORK).mkdir(exist_ok=True)
    for stale in out.glob("*/.results.json.*"):            # a write cut by a kill
        stale.unlink(missing_ok=True)
    options = {"hidden": str(hidden) if hidden else None, "unisolated": unisolated,
               "time_limit": time_limit, "test_time_limit": test_time_limit}
    options["key"] = cache.grader_key(hidden, {k: v for k, v in options.items()
                                               if k != "hidden"})
    records, todo, decided = {}, [], 0
    for sub in subs:
        inspection = job.inspect(sub, options["key"])
        path = out / sub.id / RESULTS
        record = None if force else cache.cached_record(path, inspection.key, secret, sub.id)
        if record is not None:
            records[sub.id] = record
        elif sub.path is None or inspection.error:         # nothing to run: decided here
            record = job.grade_one(sub, inspection, options)
            cache.store_record(path, record, secret)
            records[sub.id] = cache.read_record(path)
            decided += 1
        else:
            todo.append((sub, inspection))
    print(f"class: {len(subs)} submissions, {len(subs) - len(todo) - decided} already "
          f"graded, {decided + len(todo)} to grade ({decided} with no code to run) on "
          f"{min(workers, len(todo)) if todo else 0} workers", flush=True)
    write_grades(out, subs, records)
    if todo:
        _grade_on_pool(todo, subs, records, out, workers, options, secret, secret_at,
                       fork_server)
    write_grades(out, subs, records)
    write_report(out, subs, records, submissions, hidden is not None)
    return subs, records


def _grade_on_pool(todo, subs, records, out, workers, options, secret, secret_at,
                   fork_server):
    from . import forkserver
    by_id = {s.id: s for s in subs}
    server = forkserver.ForkServer() if fork_server else None
    try:
        pool = Pool(min(workers, len(todo)), out / WORK, server and server.python)
        done_count = len(subs) - len(todo)              # kept and decided: no line each
        try:
            queue = list(todo)
            while queue or pool.busy():
                for worker in pool.idle():
                    if not queue:
                        break
                    sub, inspection = queue.pop(0)
                    pool.send(worker, {"id": sub.id, "path": str(sub.path),
                                       "names": sub.names, "emails": sub.emails,
                                       "sids": sub.sids, "inspection": inspection.__dict__,
                                       "options": options, "secret": str(secret_at),
                                       "out": str((out / sub.id / RESULTS).resolve())})
                for request, finished in pool.wait():
                    sub = by_id[request["id"]]
                    path = out / sub.id / RESULTS
                    record = cache.verified_record(path, request["inspection"]["key"], secret,
                                                   sub.id) if finished else None
                    if record is None:
                        reason = ("its stored result does not verify (edited while graded?)"
                                  if finished else "the worker grading it ended (killed?)")
                        cache.store_record(path, job.record_of(
                            sub, job.Inspection(**request["inspection"]), job.GRADER_ERROR,
                            reason, hidden=options["hidden"] is not None), secret)
                        record = cache.read_record(path)
                    records[sub.id] = record
                    done_count += 1
                    progress(done_count, len(subs), sub, record)
                    write_grades(out, subs, records)
        except BaseException:
            pool.close(terminate=True)
            raise
        pool.close()
    finally:
        if server is not None:
            server.close()
