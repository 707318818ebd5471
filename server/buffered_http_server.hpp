#pragma once
// BufferedHttpServer: httplib::Server with connections that read the socket in large pieces.
//
// Debian's cpp-httplib (0.11, a compiled library) reads a request body 4 KiB at a time, each
// piece a poll() plus a recv(): a 2 MB scan costs about 1,000 system calls, ~2.5 ms on this
// machine before segmentation can start. This server keeps httplib's request parsing, routing
// and response writing (Server::process_request) and only replaces the connection under it:
// one 256 KiB buffer per connection, refilled by a non-blocking recv() first and a poll() only
// when the socket is empty; bodies larger than the buffer go straight into httplib's buffer.
// Keep-alive, read/write timeouts and the keep-alive request limit are httplib's settings.
#include <httplib.h>

namespace terragrid::server {

class BufferedHttpServer : public httplib::Server {
 private:
  bool process_and_close_socket(socket_t sock) override;
};

}  // namespace terragrid::server
