"use strict";
// Sort a table.sortable by the column whose header button was clicked; click again to reverse.
// Numeric columns (th[data-numeric]) sort by each cell's data-sort value; missing values stay last.
(function () {
  function sortKey(cell, numeric) {
    if (!numeric) {
      return cell.textContent.trim();
    }
    var raw = cell.getAttribute("data-sort");
    return raw === null || raw === "" ? null : parseFloat(raw);
  }

  function compare(a, b, numeric) {
    if (a === null || b === null) {
      return (a === null) - (b === null);
    }
    if (!numeric) {
      return a.localeCompare(b, undefined, { numeric: true });
    }
    return a < b ? -1 : a > b ? 1 : 0;
  }

  function sortBy(table, header, index) {
    var numeric = header.hasAttribute("data-numeric");
    var ascending = header.getAttribute("aria-sort") !== "ascending";
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (r, s) {
      var a = sortKey(r.cells[index], numeric);
      var b = sortKey(s.cells[index], numeric);
      var order = compare(a, b, numeric);
      return a === null || b === null || ascending ? order : -order;
    });
    Array.prototype.forEach.call(header.parentNode.cells, function (th) {
      th.setAttribute("aria-sort", "none");
    });
    header.setAttribute("aria-sort", ascending ? "ascending" : "descending");
    rows.forEach(function (row) {
      body.appendChild(row);
    });
  }

  Array.prototype.forEach.call(document.querySelectorAll("table.sortable"), function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (header, index) {
      var button = header.querySelector("button");
      if (button) {
        button.addEventListener("click", function () {
          sortBy(table, header, index);
        });
      }
    });
  });
})();
