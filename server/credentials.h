// Per-vehicle credentials (docs/API.md, "Credentials"): bearer tokens, stored only as their
// SHA-256, each allowed to act for a list of vehicle ids (or all, "*") in a role:
//   vehicle   the Localization RPCs and sessions of its vehicles
//   operator  the same, plus the operator RPCs (GetServerStats)
// The tokens file has one credential per line,
//   sha256:<64 hex digits> <vehicle|operator> <id,id,...|*> [name]
// with '#' comments and blank lines; `rigloc token new` appends one and prints its token once.
// Clients send the token as `authorization: Bearer <token>` metadata (over TLS).
#pragma once

#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

namespace rigloc {

enum class Role { kVehicle, kOperator };
std::string RoleName(Role role);
// Throws InputError naming `what` for anything but "vehicle" or "operator".
Role RoleFromName(const std::string& name, const std::string& what);

struct Credential {
  std::string name;  // for logs (never the token)
  Role role = Role::kVehicle;
  bool any_vehicle = false;           // "*"
  std::vector<std::string> vehicles;  // otherwise
  bool MayActFor(const std::string& vehicle_id) const;
};

class CredentialStore {
 public:
  // Reads a tokens file; throws InputError naming the file and line of anything malformed.
  static CredentialStore Load(const std::string& path);
  // The credential of a presented token, or null.
  const Credential* Find(const std::string& token) const;
  size_t size() const { return by_hash_.size(); }

 private:
  std::unordered_map<std::string, Credential> by_hash_;  // hex SHA-256 of the token
};

// The rule for vehicle ids everywhere (sessions, tokens files): 1..128 printable ASCII
// characters, no spaces or commas (ids reach logs, and the tokens file lists them with commas).
// Throws InputError naming `field` otherwise.
void CheckVehicleId(const std::string& id, const std::string& field);

// Lowercase hex SHA-256 of `text` (OpenSSL).
std::string Sha256Hex(const std::string& text);
// A new random token: "rlt_" and 64 hex digits (32 bytes from OpenSSL's CSPRNG).
std::string NewToken();
// The tokens-file line of a credential for `token`. Throws InputError for bad ids or names.
std::string CredentialLine(const std::string& token, Role role, const std::vector<std::string>& vehicles,
                           const std::string& name);
// Appends a line to the tokens file (created with mode 0600), flushed to disk.
void AppendCredentialLine(const std::string& path, const std::string& line);

// The server's view: the store (swapped whole on reload, so a call sees one version) and how a
// call is authenticated. Thread-safe.
class Authenticator {
 public:
  // `tokens_path` empty: no tokens, every call is let in (open), unless `require_client_identity`.
  // `certificate_identity`: a verified client certificate's common name stands for the vehicle
  // of that name (role vehicle) when the call carries no token (mutual TLS).
  Authenticator(std::string tokens_path, bool certificate_identity);

  // Reloads the tokens file; on an error the old credentials stay and the error is returned.
  std::optional<std::string> Reload();
  bool open() const { return tokens_path_.empty() && !certificate_identity_; }

  struct Result {
    bool ok = false;
    std::string error;   // UNAUTHENTICATED's message when !ok
    Credential credential;
  };
  // `authorization`: the call's authorization metadata ("" if none); `certificate_name`: the
  // verified client certificate's common name ("" if none).
  Result Authenticate(const std::string& authorization, const std::string& certificate_name) const;

 private:
  const std::string tokens_path_;
  const bool certificate_identity_;
  mutable std::mutex mutex_;  // guards store_
  std::shared_ptr<const CredentialStore> store_;
};

}  // namespace rigloc
