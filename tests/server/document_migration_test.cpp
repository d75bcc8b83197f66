// The calibrations stored before the calibration's one schema (issue 26) are migrated to their messages:
// tests/data/documents/schema6_body.paper.batch.json.gz is a body as the server of b398a14 stored it (its
// format::CalibrationToJson of the golden `paper` session, the artefacts, stored_by and history, made by that
// build's code), put into a database of the schema before (SQLite 6, PostgreSQL 4); after the migration the
// document answered for it keeps every key and number of the body, with the header keys from the columns.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <zlib.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <pqxx/pqxx>

#include "calibration_document.h"
#include "postgres_cluster.h"
#include "postgres_storage.h"
#include "sqlite_storage.h"

namespace astrocal::server {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

std::string OldBody() {
  const std::string path =
      std::string(ASTROCAL_TEST_DATA_DIR) + "/documents/schema6_body.paper.batch.json.gz";
  gzFile in = gzopen(path.c_str(), "rb");
  EXPECT_NE(in, nullptr) << path;
  std::string text;
  char buffer[1 << 16];
  int n;
  while (in != nullptr && (n = gzread(in, buffer, sizeof buffer)) > 0)
    text.append(buffer, static_cast<size_t>(n));
  if (in != nullptr) gzclose(in);
  return text;
}

// Every key of `before` is in `after` with the same value (numbers bit for bit); `after` may add keys.
void ExpectEveryKeyKept(const json& before, const json& after, const std::string& path, int* compared) {
  if (before.is_object()) {
    ASSERT_TRUE(after.is_object()) << path;
    for (const auto& [key, value] : before.items()) {
      ASSERT_TRUE(after.contains(key)) << path << "." << key << " is gone";
      ExpectEveryKeyKept(value, after[key], path + "." + key, compared);
    }
  } else if (before.is_array()) {
    ASSERT_TRUE(after.is_array()) << path;
    ASSERT_EQ(before.size(), after.size()) << path;
    for (size_t i = 0; i < before.size(); ++i)
      ExpectEveryKeyKept(before[i], after[i], fmt::format("{}[{}]", path, i), compared);
  } else if (before.is_number()) {
    ASSERT_TRUE(after.is_number()) << path;
    EXPECT_EQ(before.get<double>(), after.get<double>()) << path;
    ++*compared;
  } else {
    EXPECT_EQ(before, after) << path;
  }
}

void ExpectTheOldDocument(Storage& storage, const std::string& old_body) {
  auto record = storage.GetCalibration("PAPER-1", 1);
  ASSERT_TRUE(record.ok()) << record.status().message();
  auto api = ToApi(*record, /*with_document=*/true);
  ASSERT_TRUE(api.ok()) << api.status().message();
  const json doc = json::parse(api->calibration_json());
  int compared = 0;
  ExpectEveryKeyKept(json::parse(old_body), doc, "$", &compared);
  EXPECT_GT(compared, 5000);  // the artefacts' matrices among them
  EXPECT_EQ(doc["serial"], "PAPER-1");
  EXPECT_EQ(doc["version"], 1);
  EXPECT_EQ(doc["created_utc"], "2026-12-01T08:00:00Z");
  EXPECT_EQ(doc["session_id"], "s-old");
  EXPECT_EQ(doc["estimator_version"], "astrocal 0.4.0");
  EXPECT_EQ(doc["schema_version"], 3);
  // The typed fields a gRPC client reads are the document's numbers.
  EXPECT_EQ(api->beta_deg(0), doc["beta_deg"][0].get<double>());
  EXPECT_EQ(api->p_beta_rad2(5), doc["P_beta_rad2"][1][2].get<double>());
  EXPECT_EQ(api->stored_by().finished_by().token(), "line-mes");
  ASSERT_EQ(api->history().estimates_size(), 2);
  EXPECT_EQ(api->history().estimates(1).epoch_n(), 18);
  EXPECT_EQ(api->model_check().imu_type().key(), doc["model_check"]["imu_type"]["key"]);
  // The versions list has the same calibration, whole.
  auto list = storage.ListCalibrations("PAPER-1");
  ASSERT_TRUE(list.ok());
  ASSERT_EQ(list->size(), 1u);
  EXPECT_EQ(list->front().calibration, record->calibration);
}

std::string Escaped(const std::string& text) {
  std::string out;
  for (char c : text) out += c == '\'' ? std::string("''") : std::string(1, c);
  return out;
}

const char* kSqliteSchema6 = R"SQL(
    PRAGMA journal_mode=WAL;
    CREATE TABLE sessions (id TEXT PRIMARY KEY, session_key TEXT NOT NULL UNIQUE, serial TEXT NOT NULL,
      header BLOB NOT NULL, state TEXT NOT NULL, last_sequence INTEGER NOT NULL DEFAULT 0,
      created_utc TEXT NOT NULL, updated_utc TEXT NOT NULL, state_reason TEXT NOT NULL DEFAULT '',
      last_sample_k INTEGER, last_epoch_n INTEGER, progress BLOB NOT NULL DEFAULT x'',
      audit BLOB NOT NULL DEFAULT x'', owner TEXT NOT NULL DEFAULT '');
    CREATE TABLE packets (session_id TEXT NOT NULL REFERENCES sessions(id), sequence INTEGER NOT NULL,
      payload BLOB NOT NULL, last_sample_k INTEGER, last_epoch_n INTEGER, stored_utc TEXT NOT NULL DEFAULT '',
      UNIQUE (session_id, sequence));
    CREATE TABLE calibrations (serial TEXT NOT NULL, version INTEGER NOT NULL, created_utc TEXT NOT NULL,
      session_id TEXT NOT NULL REFERENCES sessions(id), estimator TEXT NOT NULL,
      estimator_version TEXT NOT NULL, summary BLOB NOT NULL, body TEXT NOT NULL, imu_type TEXT NOT NULL
      DEFAULT '', PRIMARY KEY (serial, version));
    CREATE INDEX calibrations_by_session ON calibrations(session_id);
    CREATE INDEX calibrations_by_imu_type ON calibrations(imu_type) WHERE imu_type <> '';
    CREATE TABLE server_probe (id INTEGER PRIMARY KEY CHECK (id = 1), written_utc TEXT NOT NULL);
    INSERT INTO sessions (id, session_key, serial, header, state, last_sequence, created_utc, updated_utc)
      VALUES ('s-old', 'k-old', 'PAPER-1', x'', 'CALIBRATED', 12, '2026-12-01T07:00:00Z', '2026-12-01T08:00:00Z');
    PRAGMA user_version=6;)SQL";

fs::path SchemaSixDatabase(const std::string& name, const std::string& body) {
  const fs::path db = testing::TestTempDir() / name;
  fs::remove(db);
  sqlite3* raw = nullptr;
  EXPECT_EQ(sqlite3_open(db.c_str(), &raw), SQLITE_OK);
  EXPECT_EQ(sqlite3_exec(raw, kSqliteSchema6, nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(raw);
  const std::string insert = fmt::format(
      "INSERT INTO calibrations VALUES ('PAPER-1', 1, '2026-12-01T08:00:00Z', 's-old', 'batch', "
      "'astrocal 0.4.0', x'0a0362617463', '{}', 'imu-type-key')",
      Escaped(body));
  EXPECT_EQ(sqlite3_exec(raw, insert.c_str(), nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(raw);
  sqlite3_close(raw);
  return db;
}

TEST(DocumentMigration, ASqliteDatabaseOfSchemaSixKeepsEveryKeyAndNumberOfItsCalibrations) {
  const std::string body = OldBody();
  ASSERT_GT(body.size(), 100000u);
  const fs::path db = SchemaSixDatabase("schema6.db", body);
  auto storage = SqliteStorage::Open(db.string(), ConvertStoredDocument);
  ASSERT_TRUE(storage.ok()) << storage.status().message();
  ExpectTheOldDocument(**storage, body);
  EXPECT_EQ((*storage)->GetCalibration("PAPER-1", 1)->imu_type, "imu-type-key");
}

TEST(DocumentMigration, ADamagedDocumentStopsTheMigrationAndChangesNothing) {
  const fs::path db = SchemaSixDatabase("schema6-damaged.db", R"({"beta_deg": [1, 2, "three"]})");
  auto storage = SqliteStorage::Open(db.string(), ConvertStoredDocument);
  ASSERT_FALSE(storage.ok());
  EXPECT_EQ(storage.status().message(),
            fmt::format("database {}: migrating to schema 7 failed, nothing changed: calibration \"PAPER-1\" "
                        "version 1: $.beta_deg[2]: a number is expected",
                        db.string()))
      << storage.status().message();
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db.c_str(), &raw), SQLITE_OK);
  sqlite3_stmt* st = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(raw, "SELECT body FROM calibrations", -1, &st, nullptr), SQLITE_OK);
  ASSERT_EQ(sqlite3_step(st), SQLITE_ROW);  // the body is still there, as it was
  EXPECT_STREQ(reinterpret_cast<const char*>(sqlite3_column_text(st, 0)), R"({"beta_deg": [1, 2, "three"]})");
  sqlite3_finalize(st);
  sqlite3_close(raw);
}

TEST(DocumentMigration, APostgresDatabaseOfSchemaFourKeepsEveryKeyAndNumberOfItsCalibrations) {
  std::string error;
  const std::string url = testing::FreshPostgresDatabase("document_migration", &error);
  ASSERT_FALSE(url.empty()) << error;
  const std::string body = OldBody();
  {
    pqxx::connection c(url);
    pqxx::work w(c);
    for (int i = 0; i < 4; ++i) w.exec(PostgresMigration(i));
    w.exec("CREATE TABLE astrocal_schema (version integer NOT NULL); INSERT INTO astrocal_schema VALUES (4)");
    w.exec(
        "INSERT INTO sessions (id, session_key, serial, header, state, last_sequence, created_utc, "
        "updated_utc) VALUES ('s-old', 'k-old', 'PAPER-1', '', 'CALIBRATED', 12, '2026-12-01T07:00:00Z', "
        "'2026-12-01T08:00:00Z')");
    w.exec_params(
        "INSERT INTO calibrations (serial, version, created_utc, session_id, estimator, "
        "estimator_version, summary, body, imu_type) VALUES ('PAPER-1', 1, '2026-12-01T08:00:00Z', "
        "'s-old', 'batch', 'astrocal 0.4.0', '', $1, 'imu-type-key')",
        body);
    w.commit();
  }
  auto storage = PostgresStorage::Open(url, 2, 10.0, nullptr, ConvertStoredDocument);
  ASSERT_TRUE(storage.ok()) << storage.status().message();
  ExpectTheOldDocument(**storage, body);
  pqxx::connection c(url);
  pqxx::read_transaction r(c);
  EXPECT_EQ(r.exec("SELECT version FROM astrocal_schema")[0][0].as<int>(), PostgresStorage::SchemaVersion());
  EXPECT_TRUE(r.exec("SELECT 1 FROM information_schema.columns WHERE table_name = 'calibrations' AND "
                     "column_name IN ('summary', 'body')")
                  .empty());
}

}  // namespace
}  // namespace astrocal::server
