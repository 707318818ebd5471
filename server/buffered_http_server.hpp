#pragma once
// BufferedHttpServer: httplib::Server with a connection layer that slow clients cannot exhaust.
//
// Debian's cpp-httplib (0.11, a compiled library) keeps httplib's request parsing, routing and
// response writing (Server::process_request); this class replaces the connection under it:
//
// - One thread per open connection, up to `max_connections` (a ConnectionThreads pool, reused):
//   a client that is slow to send its head or body, or idles on a kept-alive connection, holds
//   only its own thread, never one that another client needs. The cap, not a pool, is the limit.
// - Past the cap a new connection gets "503 too_many_connections" with Retry-After at once,
//   written from the accepting thread, and is closed.
// - A whole-request deadline (`request_timeout_s`, head and body together) and a stall timeout
//   (`read_timeout_s` without a byte); an idle kept-alive connection is closed after
//   `keep_alive_timeout_s`. A head that misses the deadline is answered 408.
// - The request head is read and checked here before httplib sees it: at most `max_header_bytes`
//   and `max_header_count` header lines (431 otherwise). A POST/PUT/PATCH/DELETE with neither
//   Content-Length nor Transfer-Encoding has no body (RFC 9112 §6.3): "Content-Length: 0" is
//   added, so that httplib does not wait for the connection to close.
// - stopAll() wakes every connection at once (an eventfd in every poll): idle ones close, a
//   request in progress gets a short grace period, so SIGTERM exits in bounded time.
// - Reads in large pieces: a per-connection buffer refilled by a non-blocking recv() first and a
//   poll() only when the socket is empty (httplib reads 4 KiB per call: a 2 MB scan would cost
//   ~1,000 system calls); it grows to 256 KiB for bodies that large.
#include <httplib.h>

#include <atomic>
#include <cstddef>

namespace terragrid::server {

struct ConnectionLimits {
  std::size_t max_connections = 512;
  double request_timeout_s = 30.0;    // head + body of one request
  double read_timeout_s = 10.0;       // no byte for this long: the request fails
  double keep_alive_timeout_s = 5.0;  // idle between two requests
  double write_timeout_s = 10.0;      // a client not reading its answer
  std::size_t max_header_count = 64;
  std::size_t max_header_bytes = 16 * 1024;  // request line + headers
};

class BufferedHttpServer : public httplib::Server {
 public:
  explicit BufferedHttpServer(const ConnectionLimits& limits);
  ~BufferedHttpServer() override;

  // listen_after_bind() with a listen backlog of max_connections: httplib listens with a backlog
  // of 5, and a burst of connections past it has its SYNs dropped (the clients retry after 1 s,
  // 3 s, ...).
  bool serve();
  // Stops accepting and wakes every connection (safe from any thread, e.g. a signal thread).
  void stopAll();
  std::size_t openConnections() const { return open_.load(); }

 private:
  bool process_and_close_socket(socket_t sock) override;

  ConnectionLimits limits_;
  int wake_fd_ = -1;  // eventfd, readable once stopping
  std::atomic<std::size_t> open_{0};
};

// For handlers (they run on the connection's thread, inside process_request):
// - the request's deadline or stall timeout passed while its body was read (answer 408);
bool requestTimedOut();
// - close the connection after this answer (the handler answered before reading the body).
void closeConnectionAfterResponse();
// - read the request's body itself, into `dst`: what the connection holds already, then recv()
//   straight into `dst` (httplib's ContentReader copies every 4 KiB twice on the way). Up to `n`
//   bytes (never past what is asked, so never into a next request); 0 when the client closed,
//   negative on an error or timeout (requestTimedOut()). For a body of known length only
//   (Content-Length, no transfer or content coding), and instead of the ContentReader, never
//   both: the bytes read count as read for the connection's framing.
long long readRequestBody(char* dst, std::size_t n);

}  // namespace terragrid::server
