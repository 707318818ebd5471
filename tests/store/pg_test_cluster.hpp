#pragma once
// The PostgreSQL cluster of the tests (a real server: scripts/pg_cluster.sh, initdb + pg_ctl on a
// Unix socket in a temporary folder). Under ctest it is the fixture's (TERRAGRID_TEST_PG_URL,
// started and stopped by the tests pg_cluster_start / pg_cluster_stop, so it is stopped even when
// tests fail); a test binary run by hand starts its own and stops it at exit. Tests that stop the
// database (outages) start a cluster of their own, so the others never see it go away.
#include <libpq-fe.h>
#include <stdlib.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <stdexcept>
#include <string>

#ifndef TERRAGRID_PG_CLUSTER_SCRIPT
#error "TERRAGRID_PG_CLUSTER_SCRIPT (scripts/pg_cluster.sh) must be defined"
#endif

namespace terragrid::test {

class PgCluster {
 public:
  // A cluster of this process's own, in a new temporary folder (started here, stopped by the
  // destructor).
  PgCluster() : own_(true) {
    char name[] = "/tmp/terragrid_pg_XXXXXX";
    if (mkdtemp(name) == nullptr) throw std::runtime_error("cannot create a folder for postgres");
    dir_ = name;
    const std::string url = script("start");
    if (url.empty()) throw std::runtime_error("scripts/pg_cluster.sh start " + dir_ + " failed");
    split(url);
  }
  // The cluster at `url` (postgresql:///db?host=DIR&user=USER), run by someone else.
  explicit PgCluster(const std::string& url) : own_(false) { split(url); }
  ~PgCluster() {
    if (own_) script("stop");
  }
  PgCluster(const PgCluster&) = delete;
  PgCluster& operator=(const PgCluster&) = delete;

  // The fixture's cluster, or one of this process's own.
  static PgCluster& shared() {
    static std::unique_ptr<PgCluster> cluster = [] {
      const char* url = std::getenv("TERRAGRID_TEST_PG_URL");
      return url && *url ? std::make_unique<PgCluster>(std::string(url))
                         : std::make_unique<PgCluster>();
    }();
    return *cluster;
  }

  std::string url(const std::string& database = "terragrid") const {
    return "postgresql:///" + database + query_;
  }
  // A new, empty database; its URL.
  std::string freshDatabase() {
    static std::atomic<int> counter{0};
    const std::string name = "t" + std::to_string(getpid()) + "_" + std::to_string(counter++) +
                             "_" + std::to_string(std::rand() % 100000);
    sql(url(), "CREATE DATABASE " + name);
    return url(name);
  }
  // Runs statements on a database; throws with the server's message.
  static void sql(const std::string& url, const std::string& statements) {
    PGconn* c = PQconnectdb(url.c_str());
    std::string error;
    if (PQstatus(c) != CONNECTION_OK) {
      error = PQerrorMessage(c);
    } else {
      PGresult* r = PQexec(c, statements.c_str());
      const auto st = PQresultStatus(r);
      if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK) error = PQresultErrorMessage(r);
      PQclear(r);
    }
    PQfinish(c);
    if (!error.empty()) throw std::runtime_error(statements + ": " + error);
  }
  // The first column of the first row of a query, as text.
  static std::string value(const std::string& url, const std::string& query) {
    PGconn* c = PQconnectdb(url.c_str());
    std::string out, error;
    if (PQstatus(c) != CONNECTION_OK) {
      error = PQerrorMessage(c);
    } else {
      PGresult* r = PQexec(c, query.c_str());
      if (PQresultStatus(r) == PGRES_TUPLES_OK && PQntuples(r) > 0)
        out = PQgetvalue(r, 0, 0);
      else
        error = PQresultErrorMessage(r);
      PQclear(r);
    }
    PQfinish(c);
    if (!error.empty()) throw std::runtime_error(query + ": " + error);
    return out;
  }
  // Stops the server keeping its data / starts it again (own clusters only).
  bool pause() { return own_ && system(command("pause").c_str()) == 0; }
  bool resume() { return own_ && system(command("resume").c_str()) == 0; }
  const std::string& dir() const { return dir_; }

 private:
  void split(const std::string& url) {
    const auto q = url.find('?');
    query_ = q == std::string::npos ? std::string() : url.substr(q);
    const auto host = url.find("host=");
    if (host != std::string::npos) dir_ = url.substr(host + 5, url.find('&', host) - host - 5);
  }
  std::string command(const std::string& what) const {
    return std::string(TERRAGRID_PG_CLUSTER_SCRIPT) + " " + what + " " + dir_ + " >/dev/null";
  }
  std::string script(const std::string& what) const {
    const std::string cmd = std::string(TERRAGRID_PG_CLUSTER_SCRIPT) + " " + what + " " + dir_;
    FILE* p = popen(cmd.c_str(), "r");
    if (p == nullptr) return {};
    std::string out;
    char buf[512];
    while (fgets(buf, sizeof(buf), p) != nullptr) out += buf;
    if (pclose(p) != 0) return {};
    while (!out.empty() && (out.back() == '\n' || out.back() == ' ')) out.pop_back();
    return out.empty() ? std::string("ok") : out;
  }

  bool own_;
  std::string dir_;
  std::string query_;  // ?host=DIR&user=USER
};

}  // namespace terragrid::test
