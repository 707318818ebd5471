#pragma once
// RawHttpClient: the benchmark's POST client (also used by the server tests for raw requests and
// by terragrid-sim --post, which streams a simulated drive into a server) — one
// kept-alive TCP connection, each request sent with one writev() (headers and body), the answer
// read in large pieces. It measures the server, not a client library: httplib's client reads 4 KiB
// per poll + recv and Python's http.client adds its own copies, both milliseconds on a 2 MB scan.
// HTTP/1.1 with Content-Length only (what terragrid-server answers); reconnects when the server
// closed the connection.
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <sys/uio.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

namespace terragrid::bench {

struct RawResponse {
  int status = 0;
  std::map<std::string, std::string> headers;  // names lower-case
  std::string body;
  std::string header(const std::string& lower_name) const {
    const auto it = headers.find(lower_name);
    return it == headers.end() ? std::string() : it->second;
  }
};

class RawHttpClient {
 public:
  // `timeout_s` > 0: a send or a read that waits longer fails (the request throws).
  RawHttpClient(std::string host, int port, double timeout_s = 0.0)
      : host_(std::move(host)), port_(port), timeout_s_(timeout_s) {}
  ~RawHttpClient() { disconnect(); }
  RawHttpClient(const RawHttpClient&) = delete;
  RawHttpClient& operator=(const RawHttpClient&) = delete;

  // Sends one POST and reads the answer; throws std::runtime_error when the server cannot be
  // reached or answers garbage. A connection the server closed in between is reopened once.
  RawResponse post(const std::string& target, const std::string& extra_headers,
                   const std::string& body, const std::string& content_type) {
    return request("POST", target, extra_headers + "Content-Type: " + content_type + "\r\n", body);
  }
  // A GET (no body), the same way.
  RawResponse get(const std::string& target, const std::string& extra_headers = "") {
    return request("GET", target, extra_headers, std::string());
  }
  // Any request; `extra_headers` are complete lines ("Name: value\r\n").
  RawResponse request(const std::string& method, const std::string& target,
                      const std::string& extra_headers, const std::string& body) {
    const std::string head = method + " " + target + " HTTP/1.1\r\nHost: " + host_ +
                             "\r\nContent-Length: " + std::to_string(body.size()) + "\r\n" +
                             extra_headers + "\r\n";
    for (int attempt = 0;; ++attempt) {
      if (fd_ < 0) connect();
      if (sendAll(head, body)) {
        RawResponse r;
        if (readResponse(r)) {
          if (r.header("connection") == "close") disconnect();
          return r;
        }
      }
      disconnect();
      if (attempt == 1) throw std::runtime_error("connection lost during " + method + " " + target);
    }
  }

  // Lower level, for tests of the connection handling: raw bytes out (any number of requests,
  // or part of one), then one answer in.
  bool sendBytes(const std::string& bytes) {
    if (fd_ < 0) connect();
    return sendAll(bytes, std::string());
  }
  // Reads the next answer; false when the server closed the connection first.
  bool receive(RawResponse& r) { return fd_ >= 0 && readResponse(r); }

 private:
  void connect() {
    addrinfo hints{};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    addrinfo* found = nullptr;
    if (::getaddrinfo(host_.c_str(), std::to_string(port_).c_str(), &hints, &found) != 0)
      throw std::runtime_error("cannot resolve " + host_);
    for (addrinfo* a = found; a && fd_ < 0; a = a->ai_next) {
      fd_ = ::socket(a->ai_family, a->ai_socktype, a->ai_protocol);
      if (fd_ >= 0 && ::connect(fd_, a->ai_addr, a->ai_addrlen) != 0) disconnect();
    }
    ::freeaddrinfo(found);
    if (fd_ < 0)
      throw std::runtime_error("cannot connect to " + host_ + ":" + std::to_string(port_));
    const int one = 1;
    ::setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    if (timeout_s_ > 0.0) {
      timeval tv{};
      tv.tv_sec = static_cast<time_t>(timeout_s_);
      tv.tv_usec = static_cast<suseconds_t>((timeout_s_ - static_cast<double>(tv.tv_sec)) * 1e6);
      ::setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
      ::setsockopt(fd_, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof tv);
    }
    buffer_.clear();
  }
  void disconnect() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }

  bool sendAll(const std::string& head, const std::string& body) {
    iovec parts[2] = {{const_cast<char*>(head.data()), head.size()},
                      {const_cast<char*>(body.data()), body.size()}};
    int first = 0;
    while (first < 2) {
      msghdr msg{};
      msg.msg_iov = parts + first;
      msg.msg_iovlen = static_cast<std::size_t>(2 - first);
      ssize_t n = ::sendmsg(fd_, &msg, MSG_NOSIGNAL);
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) return false;
      while (first < 2 && static_cast<std::size_t>(n) >= parts[first].iov_len) {
        n -= static_cast<ssize_t>(parts[first].iov_len);
        ++first;
      }
      if (first < 2) {
        parts[first].iov_base = static_cast<char*>(parts[first].iov_base) + n;
        parts[first].iov_len -= static_cast<std::size_t>(n);
      }
    }
    return true;
  }

  // Appends what the socket has to buffer_; false on EOF or error.
  bool receiveMore() {
    char chunk[256 * 1024];
    for (;;) {
      const ssize_t n = ::recv(fd_, chunk, sizeof chunk, 0);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) return false;
      buffer_.append(chunk, static_cast<std::size_t>(n));
      return true;
    }
  }

  bool readResponse(RawResponse& r) {
    std::size_t end;
    while ((end = buffer_.find("\r\n\r\n")) == std::string::npos) {
      if (!receiveMore()) return false;
    }
    const std::string head = buffer_.substr(0, end);
    buffer_.erase(0, end + 4);
    std::size_t line_end = head.find("\r\n");
    const std::string status_line = head.substr(0, line_end);
    if (status_line.rfind("HTTP/1.", 0) != 0 || status_line.size() < 12)
      throw std::runtime_error("not an HTTP answer: " + status_line);
    r.status = std::atoi(status_line.c_str() + 9);
    while (line_end != std::string::npos && line_end < head.size()) {
      const std::size_t next = head.find("\r\n", line_end + 2);
      const std::string line = head.substr(
          line_end + 2, next == std::string::npos ? std::string::npos : next - line_end - 2);
      line_end = next;
      const std::size_t colon = line.find(':');
      if (colon == std::string::npos) continue;
      std::string name = line.substr(0, colon);
      for (char& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      std::size_t v = colon + 1;
      while (v < line.size() && line[v] == ' ') ++v;
      r.headers[name] = line.substr(v);
    }
    const std::string length = r.header("content-length");
    if (length.empty()) throw std::runtime_error("answer without Content-Length");
    const std::size_t size = std::stoul(length);
    while (buffer_.size() < size) {
      if (!receiveMore()) return false;
    }
    r.body = buffer_.substr(0, size);
    buffer_.erase(0, size);
    return true;
  }

  std::string host_;
  int port_;
  double timeout_s_ = 0.0;
  int fd_ = -1;
  std::string buffer_;
};

}  // namespace terragrid::bench
