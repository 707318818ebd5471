// The connection layer against a real terragrid-server (issue 11, "eight slow clients take it
// down"): slow and idle clients hold only their own connection, a connection cap answers 503, a
// whole-request deadline, header limits, and SIGTERM exits in bounded time whatever the clients
// do. Every loop is bounded in count and time; 127.0.0.1 only.
#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "loopback_socket.hpp"
#include "server_process.hpp"

namespace terragrid::test {
namespace {

using Clock = std::chrono::steady_clock;

double msSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

std::vector<std::string> quiet(std::vector<std::string> args) {
  args.insert(args.begin(), {"--set", "octree.enabled=false"});
  return args;
}

// Opens `n` connections that each sent part of a request head and stop there.
std::vector<LoopbackSocket> halfHeads(int port, int n) {
  std::vector<LoopbackSocket> v;
  for (int i = 0; i < n; ++i) {
    v.emplace_back(port);
    v.back().send("GET /healthz HTTP/1.1\r\nHo");
  }
  return v;
}

// Opens `n` kept-alive connections that made one request and now idle.
std::vector<LoopbackSocket> idleKeepAlives(int port, int n) {
  std::vector<LoopbackSocket> v;
  for (int i = 0; i < n; ++i) {
    v.emplace_back(port);
    v.back().send(request("GET", "/healthz", port));
    v.back().read(5000);
  }
  return v;
}

// 64 connections dripping a head a byte at a time and 64 idle keep-alives (today's 8 HTTP
// threads: the server answered nothing while they were open): a new client's /healthz is
// answered, ten times in a row, each within a second.
TEST(Connections, SlowAndIdleClientsDoNotStopOthers) {
  ServerProcess server(quiet({}));
  ASSERT_TRUE(server.ready());
  auto drippers = halfHeads(server.port(), 64);
  auto idle = idleKeepAlives(server.port(), 64);
  for (int round = 0; round < 10; ++round) {
    for (auto& d : drippers) d.send("s");  // one more byte each
    const auto t0 = Clock::now();
    LoopbackSocket probe(server.port());
    ASSERT_TRUE(probe.send(request("GET", "/healthz", server.port())));
    const SimpleResponse r = probe.read(1000);
    EXPECT_EQ(r.status, 200) << "round " << round << " after " << msSince(t0) << " ms";
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(server.stop(), 0);
}

// Past server.max_connections a new connection gets 503 with Retry-After and is closed; once
// the others are gone, connections are served again.
TEST(Connections, PastTheCapA503WithRetryAfter) {
  ServerProcess server(quiet({"--set", "server.max_connections=8"}));
  ASSERT_TRUE(server.ready());
  {
    auto idle = idleKeepAlives(server.port(), 8);
    LoopbackSocket extra(server.port());
    extra.send(request("GET", "/healthz", server.port()));
    const SimpleResponse r = extra.read(2000);
    EXPECT_EQ(r.status, 503) << r.body;
    EXPECT_EQ(r.header("retry-after"), "1");
    EXPECT_NE(r.body.find("too_many_connections"), std::string::npos) << r.body;
    EXPECT_TRUE(extra.closedWithin(2000));
  }
  // The eight closed: served again (within a bounded number of tries while they wind down).
  int status = 0;
  for (int i = 0; i < 20 && status != 200; ++i) {
    LoopbackSocket again(server.port());
    again.send(request("GET", "/healthz", server.port()));
    status = again.read(2000).status;
    if (status != 200) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(status, 200);
  EXPECT_EQ(server.stop(), 0);
}

// A head dripped a byte every 200 ms never completes in time: with request_timeout_s = 1 the
// answer is 408 after about a second, although every single read is quick (the old per-read
// timeout of 10 s never fired).
TEST(Connections, AHeadTooSlowForTheRequestDeadlineIs408) {
  ServerProcess server(
      quiet({"--set", "server.request_timeout_s=1", "--set", "server.read_timeout_s=10"}));
  ASSERT_TRUE(server.ready());
  LoopbackSocket slow(server.port());
  const std::string head = request("GET", "/healthz", server.port());
  const auto t0 = Clock::now();
  SimpleResponse r;
  for (std::size_t i = 0; i < head.size() - 2 && msSince(t0) < 4000; ++i) {
    if (!slow.send(std::string(1, head[i]))) break;
    r = slow.read(200);
    if (r.status != 0) break;
  }
  if (r.status == 0) r = slow.read(1000);
  EXPECT_EQ(r.status, 408) << r.body;
  EXPECT_LT(msSince(t0), 3000);
  EXPECT_TRUE(slow.closedWithin(2000));
}

// The same for a body: a scan whose body drips is answered 408 at the deadline.
TEST(Connections, ABodyTooSlowForTheRequestDeadlineIs408) {
  ServerProcess server(quiet({"--set", "server.request_timeout_s=1"}));
  ASSERT_TRUE(server.ready());
  LoopbackSocket slow(server.port());
  ASSERT_TRUE(
      slow.send("POST /api/v1/scans HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                "application/octet-stream\r\nContent-Length: 1600\r\n\r\n"));
  const auto t0 = Clock::now();
  SimpleResponse r;
  for (int i = 0; i < 40 && r.status == 0; ++i) {
    slow.send(std::string(16, '\0'));
    r = slow.read(150);
  }
  EXPECT_EQ(r.status, 408) << r.body;
  EXPECT_LT(msSince(t0), 4000);
}

// An idle kept-alive connection is closed after keep_alive_timeout_s.
TEST(Connections, IdleKeepAliveClosedAfterItsTimeout) {
  ServerProcess server(quiet({"--set", "server.keep_alive_timeout_s=0.5"}));
  ASSERT_TRUE(server.ready());
  LoopbackSocket c(server.port());
  ASSERT_TRUE(c.send(request("GET", "/healthz", server.port())));
  EXPECT_EQ(c.read(2000).status, 200);
  const auto t0 = Clock::now();
  EXPECT_TRUE(c.closedWithin(3000));
  EXPECT_LT(msSince(t0), 2500);
}

// More header lines than server.max_header_count, or a head over server.max_header_bytes: 431,
// and the server goes on.
TEST(Connections, HeaderCountAndSizeAreLimited) {
  ServerProcess server(
      quiet({"--set", "server.max_header_count=20", "--set", "server.max_header_bytes=4096"}));
  ASSERT_TRUE(server.ready());
  std::string many;
  for (int i = 0; i < 40; ++i) many += "X-H" + std::to_string(i) + ": v\r\n";
  {
    LoopbackSocket c(server.port());
    c.send(request("GET", "/healthz", server.port(), many));
    const SimpleResponse r = c.read(2000);
    EXPECT_EQ(r.status, 431) << r.body;
    EXPECT_NE(r.body.find("too_many_headers"), std::string::npos) << r.body;
  }
  {
    LoopbackSocket c(server.port());
    c.send(request("GET", "/healthz", server.port(), "X-Big: " + std::string(8000, 'a') + "\r\n"));
    const SimpleResponse r = c.read(2000);
    EXPECT_EQ(r.status, 431) << r.body;
  }
  {
    LoopbackSocket c(server.port());
    c.send(request("GET", "/healthz", server.port(), "X-A: 1\r\nX-B: 2\r\n"));
    EXPECT_EQ(c.read(2000).status, 200);
  }
  EXPECT_EQ(server.stop(), 0);
}

// SIGTERM with 64 dripping heads, 64 idle keep-alives and a body stuck half-way: the process
// exits 0 within 2 s (the old layer waited for every slow client: still running 45 s later).
TEST(Connections, SigtermExitsWithinTwoSecondsWhateverTheClients) {
  ServerProcess server(quiet({}));
  ASSERT_TRUE(server.ready());
  auto drippers = halfHeads(server.port(), 64);
  auto idle = idleKeepAlives(server.port(), 64);
  LoopbackSocket stuck(server.port());
  stuck.send("POST /api/v1/scans HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 1600\r\n\r\n" +
             std::string(160, '\0'));
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  const auto t0 = Clock::now();
  const int status = server.stop();
  const double ms = msSince(t0);
  EXPECT_EQ(status, 0);
  EXPECT_LE(ms, 2000.0);
  std::printf("SIGTERM with 129 slow/idle clients: exited in %.0f ms\n", ms);
}

}  // namespace
}  // namespace terragrid::test
