#include "server/credentials.h"

#include <fcntl.h>
#include <openssl/evp.h>
#include <openssl/rand.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

#include "core/util/error.h"
#include "core/util/strings.h"

namespace rigloc {
namespace {

std::string Hex(const unsigned char* bytes, size_t n) {
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  for (size_t k = 0; k < n; ++k) {
    out += kHex[bytes[k] >> 4];
    out += kHex[bytes[k] & 15];
  }
  return out;
}

}  // namespace

void CheckVehicleId(const std::string& id, const std::string& field) {
  RIGLOC_CHECK_INPUT(!id.empty() && id.size() <= 128, field, " must have 1..128 characters, got ",
                     id.size());
  for (size_t k = 0; k < id.size(); ++k) {
    const unsigned char c = static_cast<unsigned char>(id[k]);
    RIGLOC_CHECK_INPUT(c > 0x20 && c < 0x7f && c != ',', field, ": '", EscapeForLog(id),
                       "' is not a vehicle id: character ", k, " (code ", static_cast<int>(c),
                       ") is a space, a comma or not printable ASCII");
  }
}

std::string RoleName(Role role) { return role == Role::kOperator ? "operator" : "vehicle"; }

Role RoleFromName(const std::string& name, const std::string& what) {
  if (name == "vehicle") return Role::kVehicle;
  if (name == "operator") return Role::kOperator;
  ThrowInputError(what, ": role '", EscapeForLog(name), "' is not vehicle or operator");
}

bool Credential::MayActFor(const std::string& vehicle_id) const {
  return any_vehicle || std::find(vehicles.begin(), vehicles.end(), vehicle_id) != vehicles.end();
}

std::string Sha256Hex(const std::string& text) {
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int length = 0;
  RIGLOC_ASSERT(EVP_Digest(text.data(), text.size(), digest, &length, EVP_sha256(), nullptr) == 1);
  return Hex(digest, length);
}

std::string NewToken() {
  unsigned char bytes[32];
  RIGLOC_CHECK_INPUT(RAND_bytes(bytes, sizeof(bytes)) == 1, "token: OpenSSL's random generator failed");
  return "rlt_" + Hex(bytes, sizeof(bytes));
}

std::string CredentialLine(const std::string& token, Role role, const std::vector<std::string>& vehicles,
                           const std::string& name) {
  RIGLOC_CHECK_INPUT(!vehicles.empty(), "credential: no vehicle ids (give ids or *)");
  std::string ids;
  for (const std::string& id : vehicles) {
    if (id != "*") CheckVehicleId(id, "credential");
    ids += (ids.empty() ? "" : ",") + id;
  }
  RIGLOC_CHECK_INPUT(name.find_first_of(" \t\r\n") == std::string::npos && name.size() <= 128,
                     "credential: name '", EscapeForLog(name), "' must be one word of at most 128 characters");
  std::string line = "sha256:" + Sha256Hex(token) + " " + RoleName(role) + " " + ids;
  if (!name.empty()) line += " " + name;
  return line;
}

void AppendCredentialLine(const std::string& path, const std::string& line) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0600);
  RIGLOC_CHECK_INPUT(fd >= 0, path, ": cannot open for appending (", std::strerror(errno), ")");
  const std::string text = line + "\n";
  const bool ok = ::write(fd, text.data(), text.size()) == static_cast<ssize_t>(text.size()) && ::fsync(fd) == 0;
  const int saved = errno;
  ::close(fd);
  RIGLOC_CHECK_INPUT(ok, path, ": cannot append (", std::strerror(saved), ")");
}

CredentialStore CredentialStore::Load(const std::string& path) {
  std::ifstream in(path);
  RIGLOC_CHECK_INPUT(in.good(), path, ": cannot open (", std::strerror(errno), ")");
  CredentialStore store;
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    if (IsCommentOrEmpty(line)) continue;
    const std::string where = path + ":" + std::to_string(number);
    const std::vector<std::string> fields = SplitWhitespace(line);
    RIGLOC_CHECK_INPUT(fields.size() == 3 || fields.size() == 4, where,
                       ": expected 'sha256:<hex> <vehicle|operator> <ids|*> [name]', got ",
                       fields.size(), " fields");
    const std::string& hash = fields[0];
    RIGLOC_CHECK_INPUT(hash.size() == 7 + 64 && hash.compare(0, 7, "sha256:") == 0 &&
                           std::all_of(hash.begin() + 7, hash.end(),
                                       [](char c) { return std::isxdigit(static_cast<unsigned char>(c)) && !std::isupper(static_cast<unsigned char>(c)); }),
                       where, ": the first field must be sha256: and 64 lowercase hex digits");
    Credential credential;
    credential.role = RoleFromName(fields[1], where);
    std::stringstream ids(fields[2]);
    std::string id;
    while (std::getline(ids, id, ',')) {
      if (id == "*") {
        credential.any_vehicle = true;
        continue;
      }
      CheckVehicleId(id, where);
      credential.vehicles.push_back(id);
    }
    RIGLOC_CHECK_INPUT(credential.any_vehicle || !credential.vehicles.empty(), where, ": no vehicle ids");
    credential.name = fields.size() == 4 ? fields[3] : "line " + std::to_string(number);
    RIGLOC_CHECK_INPUT(store.by_hash_.emplace(hash.substr(7), credential).second, where,
                       ": the same token appears twice");
  }
  return store;
}

const Credential* CredentialStore::Find(const std::string& token) const {
  const auto it = by_hash_.find(Sha256Hex(token));
  return it == by_hash_.end() ? nullptr : &it->second;
}

Authenticator::Authenticator(std::string tokens_path, bool certificate_identity)
    : tokens_path_(std::move(tokens_path)), certificate_identity_(certificate_identity) {
  if (!tokens_path_.empty())
    store_ = std::make_shared<const CredentialStore>(CredentialStore::Load(tokens_path_));
}

std::optional<std::string> Authenticator::Reload() {
  if (tokens_path_.empty()) return std::string("no --tokens file to reload");
  try {
    auto store = std::make_shared<const CredentialStore>(CredentialStore::Load(tokens_path_));
    std::lock_guard<std::mutex> lock(mutex_);
    store_ = std::move(store);
    return std::nullopt;
  } catch (const InputError& error) {
    return std::string(error.what());
  }
}

Authenticator::Result Authenticator::Authenticate(const std::string& authorization,
                                                  const std::string& certificate_name) const {
  Result result;
  if (open()) {
    result.ok = true;
    result.credential.name = "anonymous";
    result.credential.role = Role::kOperator;
    result.credential.any_vehicle = true;
    return result;
  }
  if (!authorization.empty()) {
    const std::string prefix = "Bearer ";
    if (authorization.compare(0, prefix.size(), prefix) != 0) {
      result.error = "the authorization metadata must be 'Bearer <token>'";
      return result;
    }
    std::shared_ptr<const CredentialStore> store;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      store = store_;
    }
    const Credential* credential = store ? store->Find(authorization.substr(prefix.size())) : nullptr;
    if (!credential) {
      result.error = "unknown token";
      return result;
    }
    result.ok = true;
    result.credential = *credential;
    return result;
  }
  if (certificate_identity_ && !certificate_name.empty()) {
    result.ok = true;
    result.credential.name = "certificate " + certificate_name;
    result.credential.vehicles = {certificate_name};
    return result;
  }
  result.error = certificate_identity_
                     ? "no token (authorization: Bearer <token>) and no client certificate"
                     : "no token: send 'authorization: Bearer <token>' metadata";
  return result;
}

}  // namespace rigloc
