// terragrid-server [--config FILE] [--bind ADDR] [--port N] [--set key=value]...
// Loads the configuration (default: <source>/config/default.json), serves HTTP API v1, prints
// "terragrid-server listening on http://ADDR:PORT" once ready, and on SIGINT/SIGTERM finishes the
// scans in flight, writes the whole map to the store (store.enabled) and exits 0.
#include <pthread.h>
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "map_service.hpp"
#include "routes.hpp"
#include "terragrid/config.hpp"
#include "terragrid/geo_anchor.hpp"
// httplib last (its <resolv.h> breaks Eigen).
#include <httplib.h>

#include "buffered_http_server.hpp"
#include "request_policy.hpp"
#include "server_log.hpp"

#ifdef TERRAGRID_JEMALLOC
#include <jemalloc/jemalloc.h>
// The server's allocator (server/CMakeLists.txt): jemalloc reads these options at its first
// allocation, before main (the MALLOC_CONF environment variable still overrides them).
// narenas:1: every thread allocates from one arena (thread caches in front of it), so what one
// thread freed is there for the next: with jemalloc's 8 arenas here (4 per core) a far tile's
// handler thread (one per connection) often landed in an arena without the pages earlier tiles had
// freed, and faulted fresh ones (cold tiles with > 50 page faults 29 of 222 against 8 of 222 with
// one arena or with glibc). dirty_decay_ms: a freed page stays resident for reuse and goes back to
// the kernel after about 10 s unused (30 s changed nothing for the tiles' faults); a scan's few MB
// of body, cloud and answer are taken again at once, where pages handed back each time would cost
// ~1,000 page faults per scan. The map keeper runs the decay in every arena after each checkpoint
// (MapKeeper::releaseFreedMemory). Measured: docs/benchmarks.md, "tenth session, `alloc`".
const char* malloc_conf = "narenas:1,dirty_decay_ms:10000,muzzy_decay_ms:0";
#endif

namespace {

constexpr const char* kUsage =
    "usage: terragrid-server [--config FILE] [--bind ADDR] [--port N] [--set key=value]...\n"
    "Terrain mapping server: POST scans and poses to /api/v1, GET terrain tiles, the heightmap,\n"
    "the octree, status and metrics; the web viewer at /. Prints \"terragrid-server listening\n"
    "on http://ADDR:PORT\" on stdout once ready (nothing else on stdout); logs on stderr.\n"
    "  --config FILE    configuration file (default: config/default.json of the source tree);\n"
    "                   every key, range and effect: docs/configuration.md\n"
    "  --bind ADDR      address to listen on (server.bind, default 127.0.0.1)\n"
    "  --port N         port, 0 = any free port (server.port, default 8080)\n"
    "  --set key=value  overrides one configuration key, e.g. --set server.log_level=warn\n"
    "                   (repeatable; applied after --config)\n"
    "  --help, -h       this text\n"
    "Environment: TERRAGRID_TOKEN sets server.api_token (POSTs then need\n"
    "  Authorization: Bearer <token>). SIGINT/SIGTERM finish the queued scans and exit 0.\n"
    "Routes with example answers: docs/api.md.\n";

struct Arguments {
  std::string config_path;
  std::string bind;
  std::optional<int> port;
  std::vector<std::string> overrides;
};

// Returns false (with a message) on a bad command line.
bool parseArguments(int argc, char** argv, Arguments& args, std::string& error) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&](std::string& out) {
      if (i + 1 >= argc) {
        error = a + " needs a value";
        return false;
      }
      out = argv[++i];
      return true;
    };
    std::string v;
    if (a == "--config") {
      if (!value(args.config_path)) return false;
    } else if (a == "--bind") {
      if (!value(args.bind)) return false;
    } else if (a == "--port") {
      if (!value(v)) return false;
      char* end = nullptr;
      const long port = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || *end != '\0' || port < 0 || port > 65535) {
        error = "--port must be an integer in [0, 65535], got '" + v + "'";
        return false;
      }
      args.port = static_cast<int>(port);
    } else if (a == "--set") {
      if (!value(v)) return false;
      args.overrides.push_back(v);
    } else if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      std::exit(0);
    } else {
      error = "unknown argument '" + a + "'";
      return false;
    }
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  Arguments args;
  std::string error;
  if (!parseArguments(argc, argv, args, error)) {
    std::cerr << "terragrid-server: " << error << "\n" << kUsage;
    return 2;
  }
  terragrid::Config config;
  try {
    std::string path = args.config_path;
    if (path.empty()) {
      const std::string fallback = std::string(TERRAGRID_SOURCE_DIR) + "/config/default.json";
      if (std::filesystem::exists(fallback)) path = fallback;
    }
    config = path.empty() ? terragrid::configWithOverrides(args.overrides)
                          : terragrid::loadConfig(path, args.overrides);
  } catch (const std::exception& e) {
    std::cerr << "terragrid-server: " << e.what() << "\n";
    return 2;
  }
  terragrid::server::LogLevel log_level = terragrid::server::LogLevel::kInfo;
  terragrid::server::parseLogLevel(config.server.log_level, log_level);  // validated by the loader
  terragrid::server::ServerLog::setLevel(log_level);
  if (!args.bind.empty()) config.server.bind = args.bind;
  if (args.port) config.server.port = *args.port;
  if (const char* token = std::getenv("TERRAGRID_TOKEN"); token && *token)
    config.server.api_token = token;
  terragrid::server::RouteOptions options;
  options.api_token = config.server.api_token;
  options.web_dir = config.server.web_dir.empty() ? std::string(TERRAGRID_SOURCE_DIR) + "/web"
                                                  : config.server.web_dir;
  options.cors_allowed_origins =
      terragrid::server::RequestPolicy::splitList(config.server.cors_allowed_origins);
  options.allowed_hosts = terragrid::server::RequestPolicy::splitList(config.server.allowed_hosts);
  options.loopback_bind = terragrid::server::RequestPolicy::isLoopback(config.server.bind);
  try {
    options.geo_anchor = terragrid::GeoAnchor::fromConfig(config.map.geo);
  } catch (const std::exception& e) {
    std::cerr << "terragrid-server: cannot start: " << e.what() << "\n";
    return 2;
  }

  // SIGINT/SIGTERM go to one thread (blocked everywhere else, before any thread starts).
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  std::signal(SIGPIPE, SIG_IGN);

  // A file-size limit (ulimit -f) must fail a store write, not kill the process.
  std::signal(SIGXFSZ, SIG_IGN);

  // The map store: opened before anything listens, so a bad store stops the start with its
  // message (it is never wiped or replaced).
  std::unique_ptr<terragrid::store::MapStore> store;
  if (config.store.enabled) {
    terragrid::store::StoreOptions so;
    so.backend = config.store.backend;
    so.path =
        config.store.path.empty() ? config.server.data_dir + "/map.sqlite" : config.store.path;
    so.url = config.store.url;
    so.writer = config.store.writer.empty()
                    ? terragrid::store::defaultWriterName(config.server.data_dir)
                    : config.store.writer;
    try {
      if (so.backend == "sqlite") {
        const auto folder = std::filesystem::path(so.path).parent_path();
        if (!folder.empty()) std::filesystem::create_directories(folder);
      }
      store = terragrid::store::openMapStore(so);
    } catch (const std::exception& e) {
      std::cerr << "terragrid-server: cannot start: " << e.what() << "\n";
      return 2;
    }
  }
  std::unique_ptr<terragrid::server::MapService> service_ptr;
  try {
    service_ptr = std::make_unique<terragrid::server::MapService>(config, std::move(store));
  } catch (const std::exception& e) {
    std::cerr << "terragrid-server: cannot start: " << e.what() << "\n";
    return 2;
  }
  terragrid::server::MapService& service = *service_ptr;
  terragrid::server::ConnectionLimits limits;
  limits.max_connections = static_cast<std::size_t>(config.server.max_connections);
  limits.request_timeout_s = config.server.request_timeout_s;
  limits.read_timeout_s = config.server.read_timeout_s;
  limits.keep_alive_timeout_s = config.server.keep_alive_timeout_s;
  limits.max_header_count = static_cast<std::size_t>(config.server.max_header_count);
  limits.max_header_bytes = static_cast<std::size_t>(config.server.max_header_bytes);
  terragrid::server::BufferedHttpServer server(limits);
  server.set_payload_max_length(static_cast<size_t>(config.server.max_body_bytes));
  // Small answers after big bodies: without TCP_NODELAY, Nagle + delayed ACK add up to 40 ms.
  server.set_tcp_nodelay(true);

  terragrid::server::registerRoutes(server, service, options);

  int port = config.server.port;
  if (port == 0) {
    port = server.bind_to_any_port(config.server.bind);
    if (port < 0) port = 0;
  } else if (!server.bind_to_port(config.server.bind, port)) {
    port = 0;
  }
  if (port <= 0) {
    std::cerr << "terragrid-server: cannot listen on " << config.server.bind << ":"
              << config.server.port << "\n";
    return 1;
  }

  std::atomic<std::int64_t> signalled_ns{0};
  std::thread signal_thread([&] {
    int sig = 0;
    sigwait(&signals, &sig);
    if (sig != 0) {
      signalled_ns = std::chrono::steady_clock::now().time_since_epoch().count();
      terragrid::server::ServerLog::line(
          terragrid::server::LogLevel::kInfo,
          "signal " + std::to_string(sig) + ", finishing the scans in flight");
      server.stopAll();  // idle connections close at once, requests in flight get 0.5 s
    }
  });

  const std::string host = config.server.bind.find(':') != std::string::npos
                               ? "[" + config.server.bind + "]"
                               : config.server.bind;
  terragrid::server::ServerLog::line(terragrid::server::LogLevel::kInfo,
                                     "listening on http://" + host + ":" + std::to_string(port) +
                                         " (log level " + config.server.log_level + ")");
  std::cout << "terragrid-server listening on http://" << host << ":" << port << std::endl;
  const bool ok = server.serve();
  // listen returns after the HTTP workers finished their requests; then the queued scans.
  service.stop();
  if (signal_thread.joinable()) {
    pthread_kill(signal_thread.native_handle(), SIGTERM);  // wakes sigwait if still waiting
    signal_thread.join();
  }
  if (const std::int64_t t = signalled_ns.load(); t != 0) {
    const double ms = (std::chrono::steady_clock::now().time_since_epoch().count() - t) / 1e6;
    terragrid::server::ServerLog::line(
        terragrid::server::LogLevel::kInfo,
        "stopped " + std::to_string(static_cast<long>(ms)) + " ms after the signal");
  } else {
    terragrid::server::ServerLog::line(terragrid::server::LogLevel::kInfo, "stopped");
  }
  return ok ? 0 : 1;
}
