"""Entry point for ``python -m study.identification`` (one BLAS thread per process: the fits are
small dense problems for which thread start-up costs more than it saves)."""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from study.identification.cli import main  # noqa: E402

# guarded, so that importing the module (a documentation build listing every module) runs nothing
if __name__ == "__main__":
    raise SystemExit(main())
