"""``throughput.py`` with :data:`rcq.volume.classify.LITERAL_TF` on (review234): the same frames, the TF's control
points as kernel literals in the forward march.

    python review234_throughput.py [throughput.py's arguments]
"""

from __future__ import annotations

import sys

if __name__ == "__main__":
    import throughput

    import rcq.volume.classify as classify

    classify.LITERAL_TF = True
    raise SystemExit(throughput.main(sys.argv[1:]))
