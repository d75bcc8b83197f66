// The PostgreSQL schema's versioned migrations (issue 15): run in order by PostgresStorage::Open, under an
// advisory lock, each once per database (table astrocal_schema records the version reached).
#include <iterator>

#include "postgres_storage.h"

namespace astrocal::server {

namespace {

// The migrations, in order: the schema after migration i is version i + 1.
const char* const kMigrations[] = {
    R"(CREATE TABLE sessions (
         id text PRIMARY KEY,
         session_key text NOT NULL UNIQUE,
         serial text NOT NULL,
         header bytea NOT NULL,
         state text NOT NULL,
         state_reason text NOT NULL DEFAULT '',
         last_sequence bigint NOT NULL DEFAULT 0,
         last_sample_k bigint,
         last_epoch_n bigint,
         progress bytea NOT NULL DEFAULT '',
         created_utc text NOT NULL,
         updated_utc text NOT NULL,
         audit bytea NOT NULL DEFAULT '',
         created_order bigserial);
       CREATE TABLE packets (
         session_id text NOT NULL REFERENCES sessions(id),
         sequence bigint NOT NULL,
         payload bytea NOT NULL,
         PRIMARY KEY (session_id, sequence));
       CREATE TABLE calibrations (
         serial text NOT NULL,
         version integer NOT NULL,
         created_utc text NOT NULL,
         session_id text NOT NULL REFERENCES sessions(id),
         estimator text NOT NULL,
         estimator_version text NOT NULL,
         summary bytea NOT NULL,
         body text NOT NULL,
         PRIMARY KEY (serial, version));
       CREATE INDEX calibrations_by_session ON calibrations(session_id);)",
    // 2: sessions held by one server at a time (issue 15, part 2): the holder's name, '' for none.
    R"(ALTER TABLE sessions ADD COLUMN holder text NOT NULL DEFAULT '';
       CREATE INDEX sessions_by_holder ON sessions(holder) WHERE state = 'OPEN';)",
    // 3: the IMU type of a calibration's header (issue 17, SPEC §15 "Units of one type"), '' before; the
    // order of storing, across serials.
    R"(ALTER TABLE calibrations ADD COLUMN imu_type text NOT NULL DEFAULT '';
       ALTER TABLE calibrations ADD COLUMN stored_order bigserial;
       CREATE INDEX calibrations_by_imu_type ON calibrations(imu_type, stored_order DESC) WHERE imu_type <> '';)",
    // 4: leases with a deadline (issue 23, item 3): each server's row, renewed by the database's clock; the
    // indexes of the sessions' lists filtered by state or serial.
    // Each session's owner (the token that opened it: a station lists its own; filled from the audit trails
    // in C++ by PostgresStorage::Open).
    R"(CREATE TABLE nodes (
         name text PRIMARY KEY,
         lease_until timestamptz NOT NULL,
         started_utc text NOT NULL DEFAULT '');
       ALTER TABLE sessions ADD COLUMN owner text NOT NULL DEFAULT '';
       CREATE INDEX sessions_by_state ON sessions(state, created_order);
       CREATE INDEX sessions_by_serial ON sessions(serial, created_order);
       CREATE INDEX sessions_by_owner ON sessions(owner, created_order);)",
    // 5: a calibration as its v1::Calibration message (issue 26, the calibration's one schema), made in C++
    // from its stored document by PostgresStorage::Open; the summary and body columns then go.
    R"(ALTER TABLE calibrations ADD COLUMN calibration bytea NOT NULL DEFAULT '';)",
};

}  // namespace

int PostgresStorage::SchemaVersion() {
  return static_cast<int>(std::size(kMigrations));
}

const char* PostgresMigration(int i) {
  return kMigrations[i];
}

}  // namespace astrocal::server
