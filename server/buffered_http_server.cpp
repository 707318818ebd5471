#include "buffered_http_server.hpp"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <pthread.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

namespace terragrid::server {
namespace {

using Clock = std::chrono::steady_clock;

// Set by ConnectionThreads on the accepting thread around a connection it has no room for.
thread_local bool t_refuse = false;
// Per request, on the connection's thread (see the header).
thread_local bool t_timed_out = false;
thread_local bool t_close_after = false;
class ConnectionStream;
thread_local ConnectionStream* t_stream = nullptr;  // the request in process_request

// After stopAll() a request in progress may still read or write for this long.
constexpr auto kStopGrace = std::chrono::milliseconds(500);

int msUntil(Clock::time_point t) {
  const auto ms = std::chrono::ceil<std::chrono::milliseconds>(t - Clock::now()).count();
  return static_cast<int>(std::clamp<long long>(ms, 0, INT_MAX));
}

Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

enum class Wait { kReady, kTimeout, kStopping };

// Waits up to `ms` for `events` on `fd`, or until `wake_fd` (when ≥ 0) is readable.
Wait waitFor(int fd, short events, int wake_fd, int ms) {
  pollfd p[2] = {{fd, events, 0}, {wake_fd, POLLIN, 0}};
  const nfds_t count = wake_fd >= 0 ? 2 : 1;
  const auto until = Clock::now() + std::chrono::milliseconds(ms);
  for (;;) {
    const int n = ::poll(p, count, ms);
    if (n < 0 && errno == EINTR) {
      ms = msUntil(until);
      continue;
    }
    if (n <= 0) return Wait::kTimeout;
    if (p[0].revents != 0) return Wait::kReady;  // data, or an error recv() will report
    return Wait::kStopping;
  }
}

void addressOf(const sockaddr_storage& addr, std::string& ip, int& port) {
  char text[INET6_ADDRSTRLEN] = {};
  if (addr.ss_family == AF_INET) {
    const auto& a = reinterpret_cast<const sockaddr_in&>(addr);
    ::inet_ntop(AF_INET, &a.sin_addr, text, sizeof text);
    port = ntohs(a.sin_port);
  } else if (addr.ss_family == AF_INET6) {
    const auto& a = reinterpret_cast<const sockaddr_in6&>(addr);
    ::inet_ntop(AF_INET6, &a.sin6_addr, text, sizeof text);
    port = ntohs(a.sin6_port);
  }
  ip = text;
}

bool startsWithNoCase(std::string_view text, std::string_view prefix) {
  if (text.size() < prefix.size()) return false;
  for (std::size_t i = 0; i < prefix.size(); ++i)
    if (std::tolower(static_cast<unsigned char>(text[i])) != prefix[i]) return false;
  return true;
}

// Writes a whole small answer without blocking for long (errors and refusals).
void sendAll(int fd, std::string_view data, int wake_fd, int timeout_ms) {
  const auto until = Clock::now() + std::chrono::milliseconds(timeout_ms);
  while (!data.empty()) {
    const ssize_t n = ::send(fd, data.data(), data.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
    if (n > 0) {
      data.remove_prefix(static_cast<std::size_t>(n));
      continue;
    }
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK) &&
        waitFor(fd, POLLOUT, wake_fd, msUntil(until)) == Wait::kReady)
      continue;
    return;
  }
}

std::string errorAnswer(int status, const char* reason, const char* code,
                        const std::string& message, const char* extra_headers = "") {
  const std::string body =
      std::string(R"({"error":{"code":")") + code + R"(","message":")" + message + "\"}}";
  return "HTTP/1.1 " + std::to_string(status) + " " + reason +
         "\r\nContent-Type: application/json\r\nCache-Control: no-store\r\nConnection: close\r\n" +
         extra_headers + "Content-Length: " + std::to_string(body.size()) + "\r\n\r\n" + body;
}

// Closes after reading (and dropping) what the client still sends, for up to `linger_ms`:
// closing a socket with unread data sends a reset, which can destroy the answer before the
// client has read it (a client still sending a body it was refused, say).
void closeGently(int fd, int linger_ms) {
  ::shutdown(fd, SHUT_WR);
  const auto until = Clock::now() + std::chrono::milliseconds(linger_ms);
  char sink[16384];
  for (;;) {
    const ssize_t n = ::recv(fd, sink, sizeof sink, MSG_DONTWAIT);
    if (n > 0) continue;
    if (n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) break;
    if (linger_ms <= 0 || waitFor(fd, POLLIN, -1, msUntil(until)) != Wait::kReady) break;
  }
  ::close(fd);
}

// One thread per open connection, at most `max` at a time, kept for reuse. A connection past
// the cap runs on the accepting thread with t_refuse set (process_and_close_socket answers 503
// and closes it without reading).
class ConnectionThreads final : public httplib::TaskQueue {
 public:
  explicit ConnectionThreads(std::size_t max) : max_(std::max<std::size_t>(max, 1)) {}
  ~ConnectionThreads() override = default;

  void enqueue(std::function<void()> fn) override {
    {
      std::lock_guard lock(mutex_);
      if (!shutdown_ && running_ < max_) {
        ++running_;
        jobs_.push_back(std::move(fn));
        if (jobs_.size() <= idle_) {
          cv_.notify_one();
          return;
        }
        try {
          threads_.emplace_back([this] { work(); });
          return;
        } catch (const std::system_error&) {  // no thread to be had: refuse this one
          fn = std::move(jobs_.back());
          jobs_.pop_back();
          --running_;
        }
      }
    }
    t_refuse = true;
    fn();
    t_refuse = false;
  }

  void shutdown() override {
    std::vector<std::thread> threads;
    {
      std::lock_guard lock(mutex_);
      shutdown_ = true;
      threads.swap(threads_);
    }
    cv_.notify_all();
    for (auto& t : threads) t.join();
  }

 private:
  void work() {
    pthread_setname_np(pthread_self(), "http");  // bench_store_reads' CPU per thread
    std::unique_lock lock(mutex_);
    for (;;) {
      ++idle_;
      cv_.wait(lock, [&] { return shutdown_ || !jobs_.empty(); });
      --idle_;
      if (jobs_.empty()) return;  // shutting down
      std::function<void()> fn = std::move(jobs_.front());
      jobs_.pop_front();
      lock.unlock();
      fn();
      fn = nullptr;
      lock.lock();
      --running_;
    }
  }

  const std::size_t max_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> jobs_;
  std::vector<std::thread> threads_;
  std::size_t running_ = 0;  // connections handed to a thread and not finished
  std::size_t idle_ = 0;     // threads waiting for a connection
  bool shutdown_ = false;
};

enum class Head { kComplete, kClosed, kTimeout, kTooLarge, kTooManyHeaders, kStopping };

// One accepted connection as an httplib::Stream, with the request deadline and the stop grace.
class ConnectionStream final : public httplib::Stream {
 public:
  static constexpr std::size_t kSmallBuffer = 16 * 1024;
  static constexpr std::size_t kLargeBuffer = 256 * 1024;

  ConnectionStream(int fd, int wake_fd, const ConnectionLimits& limits)
      : fd_(fd), wake_fd_(wake_fd), limits_(limits), buffer_(kSmallBuffer) {}

  // ---- httplib::Stream ----
  bool is_readable() const override { return begin_ < end_ || waitReadable(); }
  bool is_writable() const override { return waitWritable(); }

  ssize_t read(char* ptr, std::size_t size) override {
    if (begin_ == end_) {
      if (size >= buffer_.size()) return count(receive(ptr, size));  // large reads skip the copy
      const ssize_t n = receive(buffer_.data(), buffer_.size());
      if (n <= 0) return n;
      begin_ = 0;
      end_ = static_cast<std::size_t>(n);
    }
    const std::size_t n = std::min(size, end_ - begin_);
    std::memcpy(ptr, buffer_.data() + begin_, n);
    begin_ += n;
    return count(static_cast<ssize_t>(n));
  }

  // Up to `size` bytes of the request into `ptr`: buffered ones first, else recv() into `ptr`
  // (never more than asked).
  ssize_t readDirect(char* ptr, std::size_t size) {
    if (begin_ == end_) return count(receive(ptr, size));
    return read(ptr, size);
  }

  ssize_t write(const char* ptr, std::size_t size) override {
    for (;;) {
      const ssize_t n = ::send(fd_, ptr, size, MSG_NOSIGNAL | MSG_DONTWAIT);
      if (n >= 0) return n;
      if (errno == EINTR) continue;
      if ((errno != EAGAIN && errno != EWOULDBLOCK) || !waitWritable()) return -1;
    }
  }

  void get_remote_ip_and_port(std::string& ip, int& port) const override {
    sockaddr_storage addr{};
    socklen_t len = sizeof addr;
    if (::getpeername(fd_, reinterpret_cast<sockaddr*>(&addr), &len) == 0)
      addressOf(addr, ip, port);
  }
  void get_local_ip_and_port(std::string& ip, int& port) const override {
    sockaddr_storage addr{};
    socklen_t len = sizeof addr;
    if (::getsockname(fd_, reinterpret_cast<sockaddr*>(&addr), &len) == 0)
      addressOf(addr, ip, port);
  }
  socket_t socket() const override { return fd_; }

  // ---- the connection layer ----
  bool stopping() const { return stopping_; }
  std::size_t delivered() const { return delivered_; }

  // Waits for the first byte of the next request; false when the connection should close (idle
  // past the keep-alive timeout, closed by the client, or the server stopping).
  bool waitForRequest(Clock::duration idle) {
    if (begin_ < end_) return true;
    if (stopping_) return false;
    const Wait w = waitFor(fd_, POLLIN, wake_fd_, msUntil(Clock::now() + idle));
    if (w == Wait::kStopping) stopping_ = true;
    return w == Wait::kReady;
  }

  void startRequest() {
    deadline_ = Clock::now() + seconds(limits_.request_timeout_s);
    t_timed_out = false;
    t_close_after = false;
  }

  // Reads until the buffer holds a whole request head (request line, headers, empty line);
  // `head_bytes` is then its length from the buffer's start of unread data.
  Head readHead(std::size_t& head_bytes) {
    in_head_ = true;
    const Head h = readHeadBytes(head_bytes);
    in_head_ = false;
    return h;
  }

  std::string_view head(std::size_t head_bytes) const {
    return {buffer_.data() + begin_, head_bytes};
  }

 private:
  Head readHeadBytes(std::size_t& head_bytes) {
    std::size_t scanned = 0;  // bytes after begin_ already searched for the end of the head
    for (;;) {
      // Empty lines before a request line are ignored (RFC 9112 §2.2).
      while (end_ - begin_ >= 2 && buffer_[begin_] == '\r' && buffer_[begin_ + 1] == '\n') {
        begin_ += 2;
        scanned = 0;
      }
      const std::string_view data(buffer_.data() + begin_, end_ - begin_);
      const std::size_t from = scanned >= 3 ? scanned - 3 : 0;
      const std::size_t at = data.find("\r\n\r\n", from);
      if (at != std::string_view::npos) {
        head_bytes = at + 4;
        if (head_bytes > limits_.max_header_bytes) return Head::kTooLarge;
        const auto lines = static_cast<std::size_t>(
            std::count(data.begin(), data.begin() + static_cast<std::ptrdiff_t>(head_bytes), '\n'));
        if (lines > limits_.max_header_count + 2) return Head::kTooManyHeaders;
        return Head::kComplete;
      }
      scanned = data.size();
      if (data.size() >= limits_.max_header_bytes) return Head::kTooLarge;
      if (end_ == buffer_.size()) {  // make room at the end
        std::memmove(buffer_.data(), buffer_.data() + begin_, end_ - begin_);
        end_ -= begin_;
        begin_ = 0;
      }
      const ssize_t n = receive(buffer_.data() + end_, buffer_.size() - end_);
      if (n == 0) return Head::kClosed;
      if (n < 0) return t_timed_out ? Head::kTimeout : stopping_ ? Head::kStopping : Head::kClosed;
      end_ += static_cast<std::size_t>(n);
    }
  }

 public:
  // Inserts `text` at `offset` bytes into the unread data (a header added to the head).
  void insert(std::size_t offset, std::string_view text) {
    if (buffer_.size() - end_ < text.size()) buffer_.resize(end_ + text.size());
    char* at = buffer_.data() + begin_ + offset;
    std::memmove(at + text.size(), at, end_ - begin_ - offset);
    std::memcpy(at, text.data(), text.size());
    end_ += text.size();
  }

  // Reads and drops `bytes` of the request (a body its route did not read); false when they
  // did not all arrive in time.
  bool skip(std::size_t bytes) {
    char sink[16384];
    while (bytes > 0) {
      const ssize_t n = read(sink, std::min(bytes, sizeof sink));
      if (n <= 0) return false;
      bytes -= static_cast<std::size_t>(n);
    }
    return true;
  }

  // A body this large is read in 256 KiB pieces.
  void expectBody(unsigned long long bytes) {
    if (bytes > kSmallBuffer && buffer_.size() < kLargeBuffer) buffer_.resize(kLargeBuffer);
  }

 private:
  ssize_t count(ssize_t n) {
    if (n > 0) delivered_ += static_cast<std::size_t>(n);
    return n;
  }

  // recv() without blocking first; poll() only when nothing is waiting.
  ssize_t receive(char* ptr, std::size_t size) {
    for (;;) {
      const ssize_t n = ::recv(fd_, ptr, size, MSG_DONTWAIT);
      if (n >= 0) return n;
      if (errno == EINTR) continue;
      if (errno != EAGAIN && errno != EWOULDBLOCK) return -1;
      if (!waitReadable()) return -1;
    }
  }

  // Until data, the request deadline, the stall timeout, or the end of the stop grace.
  bool waitReadable() const {
    for (;;) {
      const auto stall = Clock::now() + seconds(limits_.read_timeout_s);
      auto until = std::min(deadline_, stall);
      if (stopping_) until = std::min(until, grace_end_);
      const Wait w = waitFor(fd_, POLLIN, stopping_ ? -1 : wake_fd_, msUntil(until));
      if (w == Wait::kReady) return true;
      if (w == Wait::kStopping) {
        beginStopping();
        if (in_head_) return false;  // no grace for a request whose head is not even there
        continue;
      }
      if (!stopping_ || Clock::now() < grace_end_) t_timed_out = true;
      return false;
    }
  }

  bool waitWritable() const {
    const auto write_end = Clock::now() + seconds(limits_.write_timeout_s);
    for (;;) {
      auto until = write_end;
      if (stopping_) until = std::min(until, grace_end_);
      const Wait w = waitFor(fd_, POLLOUT, stopping_ ? -1 : wake_fd_, msUntil(until));
      if (w == Wait::kReady) return true;
      if (w == Wait::kTimeout) return false;
      beginStopping();
    }
  }

  void beginStopping() const {
    stopping_ = true;
    grace_end_ = Clock::now() + kStopGrace;
  }

  int fd_;
  int wake_fd_;
  const ConnectionLimits& limits_;
  std::vector<char> buffer_;
  std::size_t begin_ = 0, end_ = 0;
  std::size_t delivered_ = 0;  // bytes handed to httplib so far
  Clock::time_point deadline_ = Clock::time_point::max();
  mutable bool stopping_ = false;
  bool in_head_ = false;
  mutable Clock::time_point grace_end_{};
};

// What the connection layer needs to know of a request head.
struct HeadFacts {
  bool needs_length = false;      // a body-carrying method without a body framing
  long long content_length = -1;  // −1: none or chunked
  bool chunked = false;
};

HeadFacts factsOf(std::string_view head) {
  HeadFacts f;
  const std::string_view method = head.substr(0, head.find(' '));
  bool framed = false;
  std::size_t at = head.find("\r\n");
  while (at != std::string_view::npos && at + 2 < head.size()) {
    const std::size_t start = at + 2;
    const std::size_t end = head.find("\r\n", start);
    const std::string_view line = head.substr(start, end - start);
    if (startsWithNoCase(line, "content-length:")) {
      framed = true;
      const std::string value(line.substr(15));
      char* stop = nullptr;
      const long long v = std::strtoll(value.c_str(), &stop, 10);
      f.content_length = v >= 0 ? v : -1;
    } else if (startsWithNoCase(line, "transfer-encoding:")) {
      framed = true;
      f.chunked = true;
    }
    at = end;
  }
  if (f.chunked) f.content_length = -1;
  f.needs_length =
      !framed && (method == "POST" || method == "PUT" || method == "PATCH" || method == "DELETE");
  return f;
}

}  // namespace

bool requestTimedOut() { return t_timed_out; }
long long readRequestBody(char* dst, std::size_t n) {
  return t_stream != nullptr ? t_stream->readDirect(dst, n) : -1;
}
void closeConnectionAfterResponse() { t_close_after = true; }

BufferedHttpServer::BufferedHttpServer(const ConnectionLimits& limits)
    : limits_(limits), wake_fd_(::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK)) {
  const std::size_t max = limits_.max_connections;
  new_task_queue = [max] { return new ConnectionThreads(max); };
  set_keep_alive_max_count(100000);  // a vehicle keeps one connection open
  set_keep_alive_timeout(static_cast<time_t>(std::ceil(limits_.keep_alive_timeout_s)));
}

BufferedHttpServer::~BufferedHttpServer() {
  if (wake_fd_ >= 0) ::close(wake_fd_);
}

bool BufferedHttpServer::serve() {
  const socket_t sock = svr_sock_;
  if (sock != INVALID_SOCKET)
    ::listen(sock, static_cast<int>(std::min<std::size_t>(limits_.max_connections, 4096)));
  return listen_after_bind();
}

void BufferedHttpServer::stopAll() {
  const std::uint64_t one = 1;
  if (wake_fd_ >= 0) {
    [[maybe_unused]] const ssize_t n = ::write(wake_fd_, &one, sizeof one);
  }
  // httplib's stop() does nothing before listen() has started: a signal just after startup
  // would be lost. Wait (bounded) until it runs.
  for (int i = 0; i < 2000 && !is_running() && svr_sock_ != INVALID_SOCKET; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  stop();
}

bool BufferedHttpServer::process_and_close_socket(socket_t sock) {
  if (t_refuse) {
    sendAll(sock,
            errorAnswer(503, "Service Unavailable", "too_many_connections",
                        "the server has " + std::to_string(limits_.max_connections) +
                            " connections open (server.max_connections); retry later",
                        "Retry-After: 1\r\n"),
            -1, 50);
    closeGently(sock, 0);
    return false;
  }
  open_.fetch_add(1);
  const int one = 1;
  ::setsockopt(sock, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  ConnectionStream stream(sock, wake_fd_, limits_);
  bool ok = false;
  int linger_ms = 0;
  for (std::size_t left = keep_alive_max_count_; left > 0; --left) {
    if (svr_sock_ == INVALID_SOCKET ||
        !stream.waitForRequest(seconds(limits_.keep_alive_timeout_s)))
      break;
    stream.startRequest();
    std::size_t head_bytes = 0;
    const Head head = stream.readHead(head_bytes);
    if (head != Head::kComplete) {
      if (head == Head::kTimeout) {
        sendAll(sock,
                errorAnswer(408, "Request Timeout", "request_timeout",
                            "the request head did not arrive within server.request_timeout_s"),
                wake_fd_, 200);
      } else if (head == Head::kTooLarge) {
        sendAll(sock,
                errorAnswer(431, "Request Header Fields Too Large", "headers_too_large",
                            "the request head is over " + std::to_string(limits_.max_header_bytes) +
                                " bytes (server.max_header_bytes)"),
                wake_fd_, 200);
      } else if (head == Head::kTooManyHeaders) {
        sendAll(sock,
                errorAnswer(431, "Request Header Fields Too Large", "too_many_headers",
                            "more than " + std::to_string(limits_.max_header_count) +
                                " header lines (server.max_header_count)"),
                wake_fd_, 200);
      }
      ok = false;
      break;
    }
    HeadFacts facts = factsOf(stream.head(head_bytes));
    if (facts.needs_length) {
      constexpr std::string_view kNoBody = "Content-Length: 0\r\n";
      stream.insert(head_bytes - 2, kNoBody);
      head_bytes += kNoBody.size();
      facts.content_length = 0;
    }
    if (facts.content_length > 0)
      stream.expectBody(static_cast<unsigned long long>(facts.content_length));
    const std::size_t before = stream.delivered();
    bool connection_closed = false;
    {
      struct Current {  // readRequestBody's stream while httplib runs the request
        explicit Current(ConnectionStream* s) { t_stream = s; }
        ~Current() { t_stream = nullptr; }
      } current(&stream);
      ok = process_request(stream, left == 1 || stream.stopping(), connection_closed, nullptr);
    }
    // A body its route did not read (answered early: 401, 403, 405, 404) is read and dropped,
    // up to server.max_body_bytes, so that the connection stays usable and the client, still
    // sending, gets its answer; a longer one closes the connection (after a lingering read).
    const std::size_t read = stream.delivered() - before;
    const std::size_t expected =
        facts.content_length >= 0 ? head_bytes + static_cast<std::size_t>(facts.content_length) : 0;
    if (ok && facts.content_length >= 0 && read < expected) {
      const std::size_t left = expected - read;
      if (left > payload_max_length_ || !stream.skip(left)) {
        linger_ms = stream.stopping() ? 200 : 1000;
        break;
      }
    }
    if (t_close_after) linger_ms = stream.stopping() ? 200 : 1000;
    if (!ok || connection_closed || t_close_after || t_timed_out || stream.stopping()) break;
  }
  closeGently(sock, linger_ms);
  open_.fetch_sub(1);
  return ok;
}

}  // namespace terragrid::server
