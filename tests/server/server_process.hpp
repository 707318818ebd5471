#pragma once
// A real terragrid-server for a test: started on a free loopback port (--port 0), its URL read
// from the line it prints on stdout once ready, stopped with SIGTERM (its exit status checked).
// TERRAGRID_TEST_SERVER in the environment names another server binary to test (the ASan+UBSan
// build of scripts/sanitize_check.sh), else the one this test was built with.
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <string>
#include <thread>
#include <utility>
#include <vector>

extern char** environ;

namespace terragrid::test {

class ServerProcess {
 public:
  // Starts the server with `args` after "--port 0"; waits up to 30 s for its URL.
  explicit ServerProcess(const std::vector<std::string>& args,
                         const std::vector<std::string>& env_extra = {}) {
    pid_ = spawn(args, env_extra, false, fd_);
    if (pid_ <= 0) return;
    // Read stdout until the URL line.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    fcntl(fd_, F_SETFL, O_NONBLOCK);
    std::string text;
    while (std::chrono::steady_clock::now() < deadline) {
      char buf[256];
      const ssize_t n = read(fd_, buf, sizeof(buf));
      if (n > 0) text.append(buf, static_cast<std::size_t>(n));
      const auto at = text.find("http://");
      if (at != std::string::npos && text.find('\n', at) != std::string::npos) {
        url_ = text.substr(at, text.find('\n', at) - at);
        const auto colon = url_.rfind(':');
        host_ = url_.substr(7, colon - 7);
        port_ = std::stoi(url_.substr(colon + 1));
        return;
      }
      if (n == 0) break;  // exited
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
  }

  ~ServerProcess() { stop(); }

  // SIGTERM, then the exit status (−1 if it did not exit within 30 s: then killed).
  int stop() {
    if (pid_ <= 0) return exit_status_;
    kill(pid_, SIGTERM);
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    int status = 0;
    while (std::chrono::steady_clock::now() < deadline) {
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        exit_status_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
        pid_ = -1;
        if (fd_ >= 0) close(fd_);
        fd_ = -1;
        return exit_status_;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    kill(pid_, SIGKILL);
    waitpid(pid_, &status, 0);
    pid_ = -1;
    exit_status_ = -1;
    return exit_status_;
  }

  // Runs a server that is expected to stop at start (a bad store, a bad option): its exit status
  // and what it wrote (stderr and stdout). A server that starts after all ("listening on") is
  // killed, so the caller sees its status, never a hang; at most `timeout_s` of output is read.
  static std::pair<int, std::string> runToExit(const std::vector<std::string>& args,
                                               double timeout_s = 20.0) {
    int fd = -1;
    const pid_t pid = spawn(args, {}, true, fd);
    std::string text;
    if (pid > 0) {
      const auto deadline = std::chrono::steady_clock::now() +
                            std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                std::chrono::duration<double>(timeout_s));
      fcntl(fd, F_SETFL, O_NONBLOCK);
      while (std::chrono::steady_clock::now() < deadline) {
        char buf[512];
        const ssize_t n = read(fd, buf, sizeof(buf));
        if (n > 0) text.append(buf, static_cast<std::size_t>(n));
        if (n == 0) break;  // exited
        if (text.find("listening on") != std::string::npos) break;
        if (n < 0) std::this_thread::sleep_for(std::chrono::milliseconds(10));
      }
      int status = 0;
      if (waitpid(pid, &status, WNOHANG) != pid) {
        kill(pid, SIGKILL);  // it started (or hangs): not what the caller expected
        waitpid(pid, &status, 0);
      }
      if (fd >= 0) close(fd);
      return {WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status), text};
    }
    if (fd >= 0) close(fd);
    return {-1, text};
  }

  bool ready() const { return port_ > 0; }
  pid_t pid() const { return pid_; }  // -1 once stopped
  const std::string& url() const { return url_; }
  const std::string& host() const { return host_; }
  int port() const { return port_; }

 private:
  // posix_spawn of the server binary with "--port 0" and `args`; its stdout (and with
  // `with_stderr` its stderr) on the pipe `fd`. The environment is ours without
  // TERRAGRID_TOKEN (a test passes the token it means), with `env_extra` set over it. −1 on
  // failure.
  static pid_t spawn(const std::vector<std::string>& args,
                     const std::vector<std::string>& env_extra, bool with_stderr, int& fd) {
    int out[2];
    fd = -1;
    if (pipe(out) != 0) return -1;
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, out[1], STDOUT_FILENO);
    if (with_stderr) posix_spawn_file_actions_adddup2(&actions, out[1], STDERR_FILENO);
    posix_spawn_file_actions_addclose(&actions, out[0]);
    const char* other = std::getenv("TERRAGRID_TEST_SERVER");
    std::vector<std::string> all = {
        other != nullptr && *other != '\0' ? other : TERRAGRID_SERVER_BIN, "--port", "0"};
    all.insert(all.end(), args.begin(), args.end());
    // The store is on by default; a test that does not ask for one says so here, so that no two
    // test servers share the working folder's data/ or start from an earlier run's map.
    if (std::none_of(args.begin(), args.end(), [](const std::string& a) {
          return a.find("store.enabled") != std::string::npos;
        }))
      all.insert(all.end(), {"--set", "store.enabled=false"});
    std::vector<char*> argv;
    for (auto& a : all) argv.push_back(a.data());
    argv.push_back(nullptr);
    std::vector<std::string> env_strings;
    for (char** e = environ; *e; ++e) {
      const std::string entry(*e);
      if (entry.rfind("TERRAGRID_TOKEN=", 0) == 0) continue;  // only what we pass
      // A variable `env_extra` sets replaces ours (getenv would find the first of two).
      const std::string key = entry.substr(0, entry.find('=') + 1);
      if (std::any_of(env_extra.begin(), env_extra.end(),
                      [&](const std::string& x) { return x.rfind(key, 0) == 0; }))
        continue;
      env_strings.push_back(entry);
    }
    env_strings.insert(env_strings.end(), env_extra.begin(), env_extra.end());
    std::vector<char*> envp;
    for (auto& e : env_strings) envp.push_back(e.data());
    envp.push_back(nullptr);
    pid_t pid = -1;
    if (posix_spawn(&pid, argv[0], &actions, nullptr, argv.data(), envp.data()) != 0) pid = -1;
    posix_spawn_file_actions_destroy(&actions);
    close(out[1]);
    fd = out[0];
    return pid;
  }

  pid_t pid_ = -1;
  int fd_ = -1;
  std::string url_, host_;
  int port_ = 0;
  int exit_status_ = -1;
};

}  // namespace terragrid::test
