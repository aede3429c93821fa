"""When the polish (:mod:`.polish`) stops early: converged, or crawling far from a minimum."""

CONVERGED = "converged"
#: P fell by less than tolerance * P in this many iterations
WINDOW = 10
#: ... or by less than STALL_FRACTION * tolerance * P in the last STALL_WINDOW: P has stopped
#: moving, and WINDOW more iterations would only confirm it (igea subdivided to 537k vertices:
#: P the same to 8 digits from iteration 6 of 13; docs/results.md "Stalled polishes")
STALL_WINDOW, STALL_FRACTION = 3, 0.01
#: from iteration 1000 on and every 100: P's relative fall in the last 100 iterations is over
#: 1e-3 and at least half the fall 300 iterations earlier (long fingers of stretched
#: triangles: ~1 % per 100 iterations up to the cap; the polishes that converge, in 73-834
#: iterations on the meshes measured, stop before 1000; docs/results.md)
CRAWLING, CRAWL_FROM, CRAWL_SPAN = "crawling", 1000, 100


def crawl_rate(history):
    """Relative fall of P over the last 100 iterations of a polish's ``history`` (P per iteration)."""
    return (history[-CRAWL_SPAN - 1] - history[-1]) / abs(history[-1])


def early_stop(history, tolerance, stop_when_crawling):
    """:data:`CONVERGED`, :data:`CRAWLING` (only with ``stop_when_crawling``) or None."""
    value = abs(history[-1])
    if len(history) > WINDOW and history[-WINDOW - 1] - history[-1] < tolerance * value:
        return CONVERGED
    if (len(history) > STALL_WINDOW
            and history[-STALL_WINDOW - 1] - history[-1] < STALL_FRACTION * tolerance * value):
        return CONVERGED
    if stop_when_crawling and _crawling(history):
        return CRAWLING
    return None


def _crawling(history):
    if len(history) - 1 < CRAWL_FROM or (len(history) - 1) % CRAWL_SPAN:
        return False
    recent = crawl_rate(history)
    return recent > 1e-3 and recent >= 0.5 * crawl_rate(history[:-3 * CRAWL_SPAN])
