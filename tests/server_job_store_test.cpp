// The service's durable job queue (service/server/job_store.hpp): states, recovery after a
// crash, idempotency, cancellation, listing; and the error text a client is shown. Each test
// works on its own database file.
#include <gtest/gtest.h>
#include <sqlite3.h>
#include <unistd.h>

#include <filesystem>
#include <set>

#include "core/core.hpp"
#include "server/job_store.hpp"
#include "server/workers.hpp"

namespace fs = std::filesystem;
using silodyn::server::JobStore;
using silodyn::server::NewCase;

namespace {

class JobStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("silodyn-jobstore-" + std::to_string(getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string db() const { return (dir_ / "silodyn.db").string(); }
  fs::path dir_;
};

const std::vector<NewCase> kTwoCases = {{"a", 15.0, ""}, {"b", 10.0, ""}};

}  // namespace

TEST_F(JobStoreTest, StudiesRunInSubmissionOrderAndFinish) {
  JobStore s(db());
  const auto first = s.submit("one", "{}", "h1", "", kTwoCases).row;
  const auto second = s.submit("two", "{}", "h2", "", kTwoCases).row;
  EXPECT_TRUE(silodyn::server::valid_study_id(first.id));
  EXPECT_NE(first.id, second.id);
  EXPECT_EQ(first.state, "queued");
  ASSERT_EQ(s.cases(first.id).size(), 2u);
  EXPECT_EQ(s.cases(first.id)[1].end_s, 10.0);

  auto claimed = s.claim_next();
  ASSERT_TRUE(claimed);
  EXPECT_EQ(claimed->id, first.id);
  EXPECT_EQ(claimed->state, "running");
  EXPECT_EQ(claimed->attempts, 1);
  s.case_started(first.id, 0);
  s.case_finished(first.id, 0, "ok", 3.5, 1.25, "");
  s.finish(first.id, "done", "", true);
  const auto done = s.get(first.id);
  ASSERT_TRUE(done);
  EXPECT_EQ(done->state, "done");
  EXPECT_TRUE(done->has_result);
  EXPECT_GT(done->finished_s, 0);
  const auto cases = s.cases(first.id);
  EXPECT_EQ(cases[0].state, "ok");
  EXPECT_DOUBLE_EQ(cases[0].simulated_s, 3.5);
  EXPECT_EQ(cases[1].state, "cancelled");  // never ran: finishing a study closes its cases

  claimed = s.claim_next();
  ASSERT_TRUE(claimed);
  EXPECT_EQ(claimed->id, second.id);
  EXPECT_FALSE(s.claim_next());  // nothing else queued
}

TEST_F(JobStoreTest, ACrashLeavesRunningStudiesToBeQueuedAgainWithFinishedCasesKept) {
  std::string id, queued_id;
  {
    JobStore s(db());
    id = s.submit("one", "{\"name\":\"one\"}", "h1", "", kTwoCases).row.id;
    queued_id = s.submit("two", "{}", "h2", "", kTwoCases).row.id;
    ASSERT_TRUE(s.claim_next());
    s.case_finished(id, 0, "ok", 15, 2, "");
    s.case_started(id, 1);
    // The process dies here: the store is dropped without any further call.
  }
  JobStore s(db());
  EXPECT_EQ(s.recover().requeued, 1);
  const auto row = s.get(id);
  ASSERT_TRUE(row);
  EXPECT_EQ(row->state, "queued");
  EXPECT_EQ(row->definition, "{\"name\":\"one\"}");
  const auto cases = s.cases(id);
  EXPECT_EQ(cases[0].state, "ok");
  EXPECT_EQ(cases[1].state, "pending");
  EXPECT_EQ(s.get(queued_id)->state, "queued");
  // The interrupted study keeps its place ahead of the one submitted after it.
  const auto again = s.claim_next();
  ASSERT_TRUE(again);
  EXPECT_EQ(again->id, id);
  EXPECT_EQ(again->attempts, 2);
}

// A study the process dies running every time (one that runs the server out of memory) is
// failed at the third death, not queued again forever ahead of the others; a clean stop
// (requeue) does not count.
TEST_F(JobStoreTest, AStudyTheServerDiesRunningThreeTimesFails) {
  std::string id, other;
  {
    JobStore s(db());
    id = s.submit("killer", "{}", "h1", "", kTwoCases).row.id;
    other = s.submit("other", "{}", "h2", "", kTwoCases).row.id;
  }
  for (int death = 1; death <= JobStore::kMaxInterruptions; ++death) {
    JobStore s(db());
    const auto r = s.recover();
    if (death > 1) {
      EXPECT_EQ(r.requeued, 1) << death;
      EXPECT_TRUE(r.failed.empty()) << death;
    }
    if (death == 1) {  // a clean stop first: requeue does not count as a death
      ASSERT_EQ(s.claim_next()->id, id);
      s.requeue(id);
    }
    const auto claimed = s.claim_next();
    ASSERT_TRUE(claimed);
    ASSERT_EQ(claimed->id, id);
    if (death == 1) s.case_finished(id, 0, "ok", 1, 1, "");  // (kept by the later attempts)
    s.case_started(id, 1);
    // dies here, in case 1, every time
  }
  JobStore s(db());
  const auto r = s.recover();
  EXPECT_EQ(r.requeued, 0);
  ASSERT_EQ(r.failed, std::vector<std::string>{id});
  const auto row = s.get(id);
  EXPECT_EQ(row->state, "failed");
  EXPECT_NE(row->error.find("died while running"), std::string::npos) << row->error;
  const auto cases = s.cases(id);
  EXPECT_EQ(cases[0].state, "ok");
  // the case it died in is the one that failed; Workers::salvage writes the results file
  EXPECT_EQ(cases[1].state, "failed");
  EXPECT_NE(cases[1].error.find("died while running this case"), std::string::npos) << cases[1].error;
  EXPECT_EQ(s.failed_without_result(), std::vector<std::string>{id});
  EXPECT_EQ(s.claim_next()->id, other);  // the queue goes on
  s.finish(id, "failed", row->error, true);
  EXPECT_TRUE(s.failed_without_result().empty());
}

// A study that finishes a case between two deaths is not the one killing the server: the count
// starts again (with two workers, a study running beside the killer is not failed with it).
TEST_F(JobStoreTest, AStudyThatProgressesBetweenDeathsIsQueuedAgain) {
  std::string id;
  {
    JobStore s(db());
    id = s.submit("beside", "{}", "h1", "", {{"a", 1.0, ""}, {"b", 1.0, ""}, {"c", 1.0, ""}, {"d", 1.0, ""}}).row.id;
  }
  for (int death = 0; death < 2 * JobStore::kMaxInterruptions; ++death) {
    JobStore s(db());
    const auto r = s.recover();
    EXPECT_TRUE(r.failed.empty()) << death;
    ASSERT_EQ(s.claim_next()->id, id);
    if (death % 2 == 1) s.case_finished(id, death / 2, "ok", 1, 1, "");  // progress every other attempt
  }
  JobStore s(db());
  EXPECT_TRUE(s.recover().failed.empty());
  EXPECT_EQ(s.get(id)->state, "queued");
}

TEST_F(JobStoreTest, IdempotencyKeyReturnsTheSameStudyOrReportsAnotherBody) {
  JobStore s(db());
  const auto a = s.submit("one", "{}", "h1", "key-1", kTwoCases);
  EXPECT_FALSE(a.replayed);
  const auto b = s.submit("one", "{}", "h1", "key-1", kTwoCases);
  EXPECT_TRUE(b.replayed);
  EXPECT_FALSE(b.key_conflict);
  EXPECT_EQ(b.row.id, a.row.id);
  const auto c = s.submit("one", "{ }", "h2", "key-1", kTwoCases);
  EXPECT_TRUE(c.key_conflict);
  EXPECT_EQ(c.row.id, a.row.id);
  EXPECT_EQ(s.list(10, 0).size(), 1u);  // neither retry made a second study
  const auto d = s.submit("one", "{}", "h1", "", kTwoCases);  // no key: a new study
  EXPECT_NE(d.row.id, a.row.id);
}

TEST_F(JobStoreTest, CancelStopsQueuedAtOnceAndMarksRunning) {
  JobStore s(db());
  const auto running = s.submit("one", "{}", "h1", "", kTwoCases).row.id;
  const auto queued = s.submit("two", "{}", "h2", "", kTwoCases).row.id;
  ASSERT_EQ(s.claim_next()->id, running);
  EXPECT_EQ(s.request_cancel(queued).value(), "cancelled");
  EXPECT_EQ(s.get(queued)->state, "cancelled");
  EXPECT_EQ(s.cases(queued)[0].state, "cancelled");
  EXPECT_EQ(s.request_cancel(running).value(), "running");
  EXPECT_TRUE(s.get(running)->cancel_requested);
  EXPECT_FALSE(s.request_cancel("0123456789abcdef01234567"));
  EXPECT_FALSE(s.claim_next());  // the cancelled one is not run
  EXPECT_TRUE(s.remove(queued));
  EXPECT_FALSE(s.get(queued));
  EXPECT_TRUE(s.cases(queued).empty());
  EXPECT_FALSE(s.remove(queued));
}

TEST_F(JobStoreTest, RequeueAfterShutdownKeepsFinishedCases) {
  JobStore s(db());
  const auto id = s.submit("one", "{}", "h1", "", kTwoCases).row.id;
  ASSERT_TRUE(s.claim_next());
  s.case_finished(id, 0, "failed", 1, 1, "diverged");
  s.case_finished(id, 1, "cancelled", 0.5, 1, "cancelled");
  s.requeue(id);
  EXPECT_EQ(s.get(id)->state, "queued");
  EXPECT_EQ(s.cases(id)[0].state, "failed");
  EXPECT_EQ(s.cases(id)[0].error, "diverged");
  EXPECT_EQ(s.cases(id)[1].state, "pending");
  s.reset_cases(id, {0});
  EXPECT_EQ(s.cases(id)[0].state, "pending");
  EXPECT_EQ(s.cases(id)[0].error, "");
}

TEST_F(JobStoreTest, ListsNewestFirstInPages) {
  JobStore s(db());
  std::vector<std::string> ids;
  for (int i = 0; i < 5; ++i) {
    std::string name = "s";  // built piecewise: GCC 12 warns falsely on "lit" + to_string
    name += std::to_string(i);
    ids.push_back(s.submit(name, "{}", "h", "", {}).row.id);
  }
  const auto page1 = s.list(2, 0);
  ASSERT_EQ(page1.size(), 2u);
  EXPECT_EQ(page1[0].id, ids[4]);
  EXPECT_EQ(page1[1].id, ids[3]);
  const auto page2 = s.list(2, page1[1].seq);
  ASSERT_EQ(page2.size(), 2u);
  EXPECT_EQ(page2[0].id, ids[2]);
  const auto page3 = s.list(2, page2[1].seq);
  ASSERT_EQ(page3.size(), 1u);
  EXPECT_EQ(page3[0].id, ids[0]);
  EXPECT_EQ(s.count_in_state("queued"), 5);
}

TEST_F(JobStoreTest, IdsAreValidatedStrictly) {
  using silodyn::server::valid_study_id;
  std::set<std::string> seen;
  for (int i = 0; i < 1000; ++i) {
    const std::string id = silodyn::server::new_study_id();
    EXPECT_TRUE(valid_study_id(id)) << id;
    seen.insert(id);
  }
  EXPECT_EQ(seen.size(), 1000u);
  for (const char* bad : {"", "0123456789abcdef0123456", "0123456789abcdef012345678", "0123456789ABCDEF01234567",
                          "../../../../etc/passwd000", "0123456789abcdef0123456/", "0123456789abcdef 1234567"})
    EXPECT_FALSE(valid_study_id(bad)) << bad;
}

TEST_F(JobStoreTest, ADatabaseFromANewerSchemaIsRefused) {
  { JobStore s(db()); }
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(db().c_str(), &raw), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(raw, "PRAGMA user_version=99", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(raw);
  try {
    JobStore s(db());
    FAIL() << "a version-99 database was opened";
  } catch (const silodyn::Error& e) {
    EXPECT_NE(std::string(e.what()).find("newer silodyn"), std::string::npos) << e.what();
  }
}

TEST_F(JobStoreTest, RefusedCasesAreStoredRefusedAndStaySo) {
  JobStore s(db());
  const std::vector<NewCase> cases = {{"a", 15.0, ""}, {"b", 10.0, "/base/solver/dem_dt_s: found 0.001 s (allowed: <= 3e-4)"}};
  const auto row = s.submit("one", "{}", "h1", "", cases).row;
  auto c = s.cases(row.id);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c[0].state, "pending");
  EXPECT_EQ(c[1].state, "refused");
  EXPECT_EQ(c[1].error, cases[1].refused);
  // A worker records it again (the CHECK constraint allows the state), a finish and a cancel
  // leave it refused.
  ASSERT_TRUE(s.claim_next());
  s.case_finished(row.id, 1, "refused", 0, 0, cases[1].refused);
  s.finish(row.id, "failed", "1 of 2 cases refused: b", true);
  c = s.cases(row.id);
  EXPECT_EQ(c[0].state, "cancelled");
  EXPECT_EQ(c[1].state, "refused");
  const auto queued = s.submit("two", "{}", "h2", "", cases).row;
  EXPECT_EQ(s.request_cancel(queued.id), std::optional<std::string>("cancelled"));
  c = s.cases(queued.id);
  EXPECT_EQ(c[0].state, "cancelled");
  EXPECT_EQ(c[1].state, "refused");
}

TEST_F(JobStoreTest, AVersion1DatabaseIsMigratedAndKeepsItsRows) {
  {
    // The version-1 schema: the cases' CHECK has no 'refused'.
    sqlite3* raw = nullptr;
    ASSERT_EQ(sqlite3_open(db().c_str(), &raw), SQLITE_OK);
    const char* v1 = R"sql(
CREATE TABLE studies (
  seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, name TEXT NOT NULL,
  state TEXT NOT NULL CHECK (state IN ('queued','running','done','failed','cancelled')),
  submitted_s REAL NOT NULL, started_s REAL NOT NULL DEFAULT 0, finished_s REAL NOT NULL DEFAULT 0,
  error TEXT NOT NULL DEFAULT '', definition TEXT NOT NULL, body_hash TEXT NOT NULL,
  idempotency_key TEXT UNIQUE, case_count INTEGER NOT NULL, attempts INTEGER NOT NULL DEFAULT 0,
  cancel_requested INTEGER NOT NULL DEFAULT 0, has_result INTEGER NOT NULL DEFAULT 0);
CREATE TABLE cases (
  study_id TEXT NOT NULL REFERENCES studies(id) ON DELETE CASCADE, idx INTEGER NOT NULL,
  name TEXT NOT NULL, state TEXT NOT NULL CHECK (state IN ('pending','running','ok','failed','cancelled')),
  simulated_s REAL NOT NULL DEFAULT 0, end_s REAL NOT NULL DEFAULT 0, wall_time_s REAL NOT NULL DEFAULT 0,
  error TEXT NOT NULL DEFAULT '', PRIMARY KEY (study_id, idx));
INSERT INTO studies (id, name, state, submitted_s, definition, body_hash, case_count)
  VALUES ('0123456789abcdef01234567', 'old', 'done', 1.0, '{}', 'h', 1);
INSERT INTO cases (study_id, idx, name, state, end_s, wall_time_s) VALUES ('0123456789abcdef01234567', 0, 'a', 'ok', 15, 2.5);
INSERT INTO studies (id, name, state, submitted_s, definition, body_hash, case_count)
  VALUES ('89abcdef0123456789abcdef', 'was-running', 'running', 2.0, '{}', 'h3', 1);
PRAGMA user_version=1;
)sql";
    ASSERT_EQ(sqlite3_exec(raw, v1, nullptr, nullptr, nullptr), SQLITE_OK) << sqlite3_errmsg(raw);
    ASSERT_NE(sqlite3_exec(raw, "UPDATE cases SET state='refused'", nullptr, nullptr, nullptr), SQLITE_OK)
        << "the version-1 CHECK refuses the new state";
    sqlite3_close(raw);
  }
  JobStore s(db());
  // the version-3 column (interruptions) is there: the study the old server died running is queued again
  EXPECT_EQ(s.recover().requeued, 1);
  EXPECT_EQ(s.get("89abcdef0123456789abcdef")->state, "queued");
  const auto old = s.get("0123456789abcdef01234567");
  ASSERT_TRUE(old);
  EXPECT_EQ(old->state, "done");
  auto c = s.cases(old->id);
  ASSERT_EQ(c.size(), 1u);
  EXPECT_EQ(c[0].state, "ok");
  EXPECT_EQ(c[0].wall_time_s, 2.5);
  s.case_finished(old->id, 0, "refused", 0, 0, "x");  // the migrated CHECK allows it
  EXPECT_EQ(s.cases(old->id)[0].state, "refused");
  const auto fresh = s.submit("new", "{}", "h2", "", {{"b", 1.0, "why"}}).row;
  EXPECT_EQ(s.cases(fresh.id)[0].state, "refused");
  EXPECT_TRUE(s.remove(old->id));  // the foreign key still cascades
  EXPECT_TRUE(s.cases(old->id).empty());
}

TEST(ClientErrorText, OneLineWithoutTheServersPaths) {
  const std::string raw = "writing /srv/silodyn/studies/ab/result.h5 failed:\n  H5Dwrite: no space\n\tmajor: IO";
  const std::string t = silodyn::server::client_error_text(raw, "/srv/silodyn");
  EXPECT_EQ(t, "writing DATA/studies/ab/result.h5 failed:   H5Dwrite: no space  major: IO");
  EXPECT_EQ(silodyn::server::client_error_text(std::string(5000, 'x'), "/d").size(), 2000u);
}
