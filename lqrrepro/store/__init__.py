"""The experiment database (SQLite or PostgreSQL): runs, leases, results and provenance.

``Store`` owns every SQL statement of the project; ``frames`` reads results as pandas frames.
"""

from lqrrepro.store.errors import (
    BadDatabaseUrl,
    DatabaseUnavailable,
    NetworkFilesystem,
    SchemaTooNew,
    SchemaTooOld,
    StoreError,
    UnknownSelection,
)
from lqrrepro.store.models import SCHEMA_VERSION, RunState
from lqrrepro.store.store import (
    Claim,
    ClaimableCohort,
    ClaimableRun,
    ClaimedRun,
    ClaimScope,
    FailedRun,
    Provenance,
    QueueResult,
    RetryResult,
    RunFilter,
    RunSpec,
    StatusReport,
    Store,
    WriteReport,
)

__all__ = [
    "SCHEMA_VERSION",
    "BadDatabaseUrl",
    "Claim",
    "ClaimableCohort",
    "ClaimScope",
    "ClaimableRun",
    "ClaimedRun",
    "DatabaseUnavailable",
    "FailedRun",
    "NetworkFilesystem",
    "Provenance",
    "QueueResult",
    "RetryResult",
    "RunFilter",
    "RunSpec",
    "RunState",
    "SchemaTooNew",
    "SchemaTooOld",
    "StatusReport",
    "Store",
    "StoreError",
    "UnknownSelection",
    "WriteReport",
]
